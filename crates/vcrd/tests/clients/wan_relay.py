"""A WAN between two networks for the fleet's tests, where the kernel has no netem: a TCP
relay that listens on LISTEN, connects each accepted connection to TARGET, and delivers every
byte DELAY_MS later than it arrived, in order, both ways. Prints `ready` once it listens and
runs until its standard input closes.

    wan_relay.py LISTEN_HOST:PORT TARGET_HOST:PORT DELAY_MS
"""

import asyncio
import sys
import time


async def pipe(reader, writer, delay_s):
    queue = asyncio.Queue()

    async def deliver():
        while True:
            due, data = await queue.get()
            if data is None:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.create_task(deliver())
    try:
        while True:
            data = await reader.read(65536)
            if not data:
                break
            queue.put_nowait((time.monotonic() + delay_s, data))
    except ConnectionError:
        pass
    queue.put_nowait((0.0, None))
    try:
        await task
    except ConnectionError:
        pass


async def main(listen, target, delay_s):
    lhost, lport = listen.rsplit(":", 1)
    thost, tport = target.rsplit(":", 1)

    async def accepted(reader, writer):
        try:
            up_reader, up_writer = await asyncio.open_connection(thost, int(tport))
        except OSError:
            writer.close()
            return
        await asyncio.gather(pipe(reader, up_writer, delay_s), pipe(up_reader, writer, delay_s))

    server = await asyncio.start_server(accepted, lhost, int(lport))
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.read)
    server.close()


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2], float(sys.argv[3]) / 1e3))
