"""The wire contract of vgiga: the gRPC `.proto` files, their generated stubs, the one
frame/voxel convention (`vgiga_proto.grid`) that every component imports, and the detect
request's fields and grid checks, declared once (`vgiga_proto.request`)."""
