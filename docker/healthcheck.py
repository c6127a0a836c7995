"""Container healthcheck: exit 0 once a gRPC server answers at every ``HOST:PORT`` given.

``python docker/healthcheck.py 127.0.0.1:9001`` completes an HTTP/2 handshake with the
service (a bare TCP connect would also pass for a port bound by something else).
"""

from __future__ import annotations

import sys

import grpc

TIMEOUT_S = 3.0


def answers(address: str, timeout_s: float = TIMEOUT_S) -> bool:
    """Whether a gRPC server completes a connection at ``address`` within ``timeout_s``."""
    channel = grpc.insecure_channel(address)
    try:
        grpc.channel_ready_future(channel).result(timeout=timeout_s)
        return True
    except grpc.FutureTimeoutError:
        return False
    finally:
        channel.close()


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python docker/healthcheck.py HOST:PORT [HOST:PORT ...]", file=sys.stderr)
        return 2
    silent = [address for address in argv if not answers(address)]
    for address in silent:
        print(f"healthcheck: no gRPC server answers at {address}", file=sys.stderr)
    return 1 if silent else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
