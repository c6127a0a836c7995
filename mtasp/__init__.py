"""MT-ASP: Multi-Teacher Asymmetric Self-Play, as a distributed training service on Cogment."""

import os

# Before anything imports grpc. Its fork handlers restart gRPC's poller threads in a forked child;
# a child that Popen forks with a preexec_fn (every service and grid cell here, to die with its
# parent) then closes their epoll descriptor before exec, and aborts (SIGABRT: 13-22 of 60 forks
# beside an active channel, measured; none with the handlers off). Nothing here forks without exec.
os.environ.setdefault("GRPC_ENABLE_FORK_SUPPORT", "0")

__version__ = "0.1.0"
