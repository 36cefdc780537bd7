"""A slow, lossy TCP link in userspace: ``python -m tests.multihost.lossy_proxy LISTEN TARGET [options]``.

This machine's kernel has no ``netem`` qdisc, so a worker's bad link to Redis is this proxy in the
worker's path (run on the worker's host, the worker's ``PSSFARM_REDIS_URL`` pointing at it). What a
lossy link does to the bytes a program sees, it does:

- **delay**: every chunk arrives ``--delay-ms`` (+ up to ``--jitter-ms``) after it was sent, in
  order (a chunk never overtakes the one before it, as TCP delivers);
- **loss**: with probability ``--loss`` a chunk is held back ``--loss-stall-ms`` more, what a lost
  segment costs a TCP stream (the retransmission timeout; TCP itself never loses bytes);
- **bandwidth**: at most ``--rate-kbps`` kilobytes a second each way (0: no cap);
- **resets**: each connection is cut after an exponentially distributed lifetime of mean
  ``--reset-mean-s`` (0: never), both sides closed at once, as a NAT or a load balancer dropping
  state does.

Seeded (``--seed``), so a run's faults can be told again. Prints ``listening`` once it accepts.
"""

from __future__ import annotations

import argparse
import asyncio
import random
import time


class Link:
    """One direction's faults: when each chunk may be delivered."""

    def __init__(self, args: argparse.Namespace, rng: random.Random):
        self.args, self.rng = args, rng
        self.last_release = 0.0
        self.sent = 0.0  # when the chunks so far are all on the wire

    def release_time(self, size: int) -> float:
        a = self.args
        delay = a.delay_ms + self.rng.random() * a.jitter_ms
        if self.rng.random() < a.loss:
            delay += a.loss_stall_ms
        # On the wire after the chunk before it (the link's bandwidth), then the delay.
        wire = size / (a.rate_kbps * 1000.0) if a.rate_kbps > 0 else 0.0
        self.sent = max(self.sent, time.monotonic()) + wire
        self.last_release = max(self.last_release, self.sent + delay / 1000.0)
        return self.last_release


async def pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, link: Link) -> None:
    """Copy reader to writer through ``link``: a reading task queues chunks with their release times
    and this one writes them out in order when they are due."""
    queue: asyncio.Queue = asyncio.Queue(maxsize=4)  # backpressure: a slow link slows the sender

    async def read() -> None:
        while chunk := await reader.read(16384):
            await queue.put((link.release_time(len(chunk)), chunk))
        await queue.put((link.release_time(0), b""))

    reading = asyncio.create_task(read())
    try:
        while True:
            due, chunk = await queue.get()
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            if not chunk:
                break
            writer.write(chunk)
            await writer.drain()
    finally:
        reading.cancel()
        writer.close()


async def serve(args: argparse.Namespace) -> None:
    rng = random.Random(args.seed)
    target_host, target_port = args.target.rsplit(":", 1)

    async def connection(client_reader, client_writer):
        try:
            server_reader, server_writer = await asyncio.open_connection(target_host, int(target_port))
        except OSError:
            client_writer.close()
            return
        both = asyncio.gather(pipe(client_reader, server_writer, Link(args, rng)),
                              pipe(server_reader, client_writer, Link(args, rng)))
        lifetime = rng.expovariate(1.0 / args.reset_mean_s) if args.reset_mean_s > 0 else None
        try:
            await asyncio.wait_for(both, lifetime)
        except (asyncio.TimeoutError, ConnectionError, OSError):
            pass  # a reset, or one side went away: close both
        finally:
            for writer in (client_writer, server_writer):
                writer.transport.abort()

    host, port = args.listen.rsplit(":", 1)
    server = await asyncio.start_server(connection, host, int(port))
    print("listening", flush=True)
    async with server:
        await server.serve_forever()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("listen", help="HOST:PORT to accept on")
    parser.add_argument("target", help="HOST:PORT to forward to")
    parser.add_argument("--delay-ms", type=float, default=20.0)
    parser.add_argument("--jitter-ms", type=float, default=10.0)
    parser.add_argument("--loss", type=float, default=0.02)
    parser.add_argument("--loss-stall-ms", type=float, default=300.0)
    parser.add_argument("--rate-kbps", type=float, default=0.0)
    parser.add_argument("--reset-mean-s", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    asyncio.run(serve(parser.parse_args()))


if __name__ == "__main__":
    main()
