"""A WAN between two networks for the fleet's tests, where the kernel has no netem: a TCP
relay that listens on LISTEN, connects each accepted connection to TARGET, and delivers every
byte DELAY_MS later than it arrived, in order, both ways. With KBIT_S, the uplink (from the
side that connects, toward TARGET) carries at most that many kilobits a second, and holds at
most a quarter second of them waiting: past that it stops reading, so that the sender's own
queue fills, as in front of a congested radio. Prints `ready` once it listens and runs until its standard input closes.

    wan_relay.py LISTEN_HOST:PORT TARGET_HOST:PORT DELAY_MS [KBIT_S]
"""

import asyncio
import sys
import time


async def pipe(reader, writer, delay_s, kbit_s):
    queue = asyncio.Queue()
    # Bytes read but not yet delivered, and what the capacity lets wait.
    waiting = [0]
    room = kbit_s * 1000 / 8 * 0.25 if kbit_s else None
    drained = asyncio.Event()

    async def deliver():
        free_at = time.monotonic()
        while True:
            due, data = await queue.get()
            if data is None:
                break
            if kbit_s:
                # The link's serialisation: each chunk leaves once the one before it has.
                free_at = max(free_at, due) + len(data) * 8 / (kbit_s * 1000)
                due = free_at
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
            waiting[0] -= len(data)
            drained.set()
        writer.close()

    task = asyncio.create_task(deliver())
    try:
        while True:
            while room is not None and waiting[0] > room:
                drained.clear()
                await drained.wait()
            data = await reader.read(1500 if kbit_s else 65536)
            if not data:
                break
            waiting[0] += len(data)
            queue.put_nowait((time.monotonic() + delay_s, data))
    except ConnectionError:
        pass
    queue.put_nowait((0.0, None))
    try:
        await task
    except ConnectionError:
        pass


async def main(listen, target, delay_s, kbit_s):
    lhost, lport = listen.rsplit(":", 1)
    thost, tport = target.rsplit(":", 1)

    async def accepted(reader, writer):
        try:
            up_reader, up_writer = await asyncio.open_connection(thost, int(tport))
        except OSError:
            writer.close()
            return
        await asyncio.gather(
            pipe(reader, up_writer, delay_s, kbit_s), pipe(up_reader, writer, delay_s, None)
        )

    server = await asyncio.start_server(accepted, lhost, int(lport))
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.read)
    server.close()


if __name__ == "__main__":
    kbit_s = float(sys.argv[4]) if len(sys.argv) > 4 else None
    asyncio.run(main(sys.argv[1], sys.argv[2], float(sys.argv[3]) / 1e3, kbit_s))
