"""ProtoGE Lab: the viser server, background jobs and the `protoge` command line."""
