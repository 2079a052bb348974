"""The wire contract of vgiga: the gRPC `.proto` files, their generated stubs, and the
one frame/voxel convention (`vgiga_proto.grid`) that every component imports."""
