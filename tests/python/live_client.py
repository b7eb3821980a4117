"""A Foxglove WebSocket client for the live view's tests, on the `websockets` package.

    live_client.py URL OUT.json [--stall SECONDS]

Connects to URL (retrying for 20 s while nothing listens), reads the server's `serverInfo`
and its `advertise`, subscribes to every channel and keeps every binary message it receives
until the server closes the connection. With --stall it subscribes and then reads nothing for
SECONDS, as a client that cannot keep up. Writes OUT.json: the advertised channels and the
messages (topic, timestamp, payload in hex), in the order received.
"""

import asyncio
import json
import struct
import sys
import time

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def connect(url):
    deadline = time.monotonic() + 20
    while True:
        try:
            return await websockets.connect(
                url, subprotocols=SUBPROTOCOLS, max_size=None, max_queue=16
            )
        except (OSError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)


async def main(url, out, stall):
    ws = await connect(url)
    channels = {}
    server_info = None
    messages = []
    subscribed = {}
    try:
        while True:
            frame = await ws.recv()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    server_info = msg
                elif msg.get("op") == "advertise":
                    fresh = [c for c in msg["channels"] if c["id"] not in channels]
                    for c in fresh:
                        channels[c["id"]] = c
                    subs = []
                    for c in fresh:
                        sub_id = len(subscribed) + 1
                        subscribed[sub_id] = c["id"]
                        subs.append({"id": sub_id, "channelId": c["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if stall and len(channels) >= 7:
                        # Reads nothing more: the server's queues and the sockets fill up.
                        await asyncio.sleep(stall)
                        break
                continue
            if frame[0] != 0x01:
                continue
            sub_id, timestamp = struct.unpack_from("<IQ", frame, 1)
            channel = channels[subscribed[sub_id]]
            messages.append(
                {
                    "topic": channel["topic"],
                    "timestamp": timestamp,
                    "data": frame[13:].hex(),
                }
            )
    except websockets.exceptions.ConnectionClosed:
        pass
    finally:
        await ws.close()
    with open(out, "w") as f:
        json.dump(
            {
                "subprotocol": ws.subprotocol,
                "server_info": server_info,
                "channels": list(channels.values()),
                "messages": messages,
            },
            f,
        )


if __name__ == "__main__":
    args = sys.argv[1:]
    stall = 0.0
    if "--stall" in args:
        i = args.index("--stall")
        stall = float(args[i + 1])
        del args[i : i + 2]
    asyncio.run(main(args[0], args[1], stall))
