"""Code generated from proto/hec.proto by grpcio-tools (``python -m hec_gym._generate``)."""
