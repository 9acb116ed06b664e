"""A Foxglove WebSocket client (the `websockets` package) against `aero run --foxglove`.

Connects with the SDK's subprotocol, reads serverInfo and the advertised channels,
tries what a read-only server must refuse (a client advertise, parameters, a
service call), subscribes to every channel and collects messages until the
identification topic says `identified` (or --seconds pass). Prints one JSON object.
"""

import argparse
import json
import struct
import time

from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1"]
# Server-to-client binary opcode of a message on a subscription.
MESSAGE_DATA = 0x01


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--seconds", type=float, default=120.0)
    args = ap.parse_args()

    out = {"statuses": [], "counts": {}, "identification": [], "loop_last": None}
    with connect(args.url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=30) as ws:
        out["subprotocol"] = ws.subprotocol
        channels = {}
        deadline = time.monotonic() + args.seconds
        subscribed = False
        while time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                op = msg.get("op")
                if op == "serverInfo":
                    out["server_info"] = msg
                elif op == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                    out["channels"] = [
                        {
                            "topic": c["topic"],
                            "encoding": c["encoding"],
                            "schemaName": c["schemaName"],
                            "schemaEncoding": c.get("schemaEncoding"),
                            "schema": json.loads(c["schema"]) if c.get("schema") else None,
                        }
                        for c in channels.values()
                    ]
                elif op == "status":
                    out["statuses"].append(msg)
                if channels and not subscribed:
                    # What a read-only server refuses: publishing, parameters, services.
                    ws.send(json.dumps({"op": "advertise", "channels": [
                        {"id": 1, "topic": "/aero/command", "encoding": "json", "schemaName": "x"}]}))
                    ws.send(json.dumps({"op": "setParameters",
                                        "parameters": [{"name": "CTL_K2", "value": 1.0}]}))
                    ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "q"}))
                    subs = [{"id": i, "channelId": cid} for i, cid in enumerate(channels)]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    out["subscriptions"] = {str(s["id"]): channels[s["channelId"]]["topic"] for s in subs}
                    subscribed = True
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, _ts = struct.unpack_from("<IQ", frame, 1)
            topic = out["subscriptions"][str(sub_id)]
            body = json.loads(frame[13:])
            out["counts"][topic] = out["counts"].get(topic, 0) + 1
            if topic == "/aero/identification":
                out["identification"].append(body)
                if body["verdict"] == "identified":
                    break
            elif topic == "/aero/loop":
                out["loop_last"] = body
    # Keep the output small: the first, then every 10th, and the last.
    ident = out["identification"]
    out["identification"] = ident[:1] + ident[10:-1:10] + ident[-1:]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
