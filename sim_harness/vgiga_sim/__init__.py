"""PyBullet simulation harness: clutter scenes, a free-floating parallel-jaw hand, TSDF
fusion, self-supervised data generation and the clutter-removal benchmark.

It talks to models only through the service API (vgiga_client); it never imports the
model core or the service."""
