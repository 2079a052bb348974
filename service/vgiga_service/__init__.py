"""The stateless vgiga server: model repository, REST (FastAPI) and gRPC transports."""
