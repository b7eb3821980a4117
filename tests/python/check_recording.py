"""Reads a recording of `supervisor run --record FILE.mcap` with the Python `mcap` library
(CRC checks on) and checks it against the run's report.

    check_recording.py FILE.mcap REPORT.json
    check_recording.py FILE.mcap --valid

Checks: the topic, schema name and encodings of every channel; every message valid against
its channel's JSON Schema; `log_time` = round(tick * dt * 1e9) and `sequence` = tick; one
`/replay/step` per tick from 0 to the end (a tick run again by a later plant epoch counts
once, the later epoch's); the held ranges equal to the report's `agents[].held`; one epoch per
plant start; a float64 replay `p += dt * u` from the first keyframe equal to the report's
`final_positions` bit for bit; the metadata and attachments. The summary names the chunks'
compressions. With `--valid` (a run that made no report), only
that the file is whole (summary, CRCs), its channels and that every message is valid, and
the event log's messages. Prints one JSON summary; exits 1 on the first failed check.
"""

import json
import sys

import jsonschema
from mcap.reader import make_reader

EXPECTED = {
    "/formation/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/formation/symmetry": "formation.Symmetry",
    "/plant/timing": "formation.PlantTiming",
    "/supervisor/events": "foxglove.Log",
    "/replay/step": "formation.ReplayStep",
    "/replay/keyframe": "formation.ReplayKeyframe",
}
STATUSES = {"used", "held_down", "held_late", "held_rejected", "held_connecting"}


def fail(message):
    print(json.dumps({"ok": False, "error": message}))
    sys.exit(1)


def check(condition, message):
    if not condition:
        fail(message)


def bits(x):
    return float(x).hex()


def ranges(ticks):
    out = []
    for k in ticks:
        if out and out[-1][1] + 1 == k:
            out[-1][1] = k
        else:
            out.append([k, k])
    return out


def main():
    path, report_path = sys.argv[1], sys.argv[2]
    valid_only = report_path == "--valid"
    report = None
    if not valid_only:
        with open(report_path) as f:
            report = json.load(f)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        check(summary is not None, "no summary section")
        # How the chunks are compressed ("" for none): the reader decompresses each it reads.
        compression = sorted({c.compression for c in summary.chunk_indexes})
        channels = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            channels[cid] = (ch, schema)
            check(ch.topic in EXPECTED, f"unexpected topic {ch.topic}")
            check(schema.name == EXPECTED[ch.topic], f"{ch.topic}: schema {schema.name}")
            check(schema.encoding == "jsonschema", f"{ch.topic}: schema encoding {schema.encoding}")
            check(ch.message_encoding == "json", f"{ch.topic}: message encoding {ch.message_encoding}")
        check(sorted(c.topic for c, _ in channels.values()) == sorted(EXPECTED), "missing channels")
        validators = {
            cid: jsonschema.Draft202012Validator(json.loads(s.data)) for cid, (_, s) in channels.items()
        }
        for v in validators.values():
            v.check_schema(v.schema)
        if valid_only:
            counts, events = {}, []
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                data = json.loads(message.data)
                errors = sorted(validators[channel.id].iter_errors(data), key=str)
                check(not errors, f"{channel.topic} seq {message.sequence}: {errors[:1]}")
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == "/supervisor/events":
                    events.append(data["message"])
            names = [m.name for m in reader.iter_metadata()]
            print(json.dumps({"ok": True, "compression": compression, "counts": counts, "events": events, "metadata": names,
                              "attachments": [a.name for a in reader.iter_attachments()]}))
            return
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        check("formation.run" in metadata and "formation.build" in metadata, f"metadata {list(metadata)}")
        for key in ("version", "git_commit", "rustc", "target"):
            check(metadata["formation.build"].get(key), f"formation.build has no {key}")
        check(metadata["formation.run"].get("n") == str(report["n"]), "formation.run n")
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        check("scenario.toml" in attachments, "no scenario.toml attachment")
        check("report.json" in attachments, "no report.json attachment")
        attached = json.loads(attachments["report.json"])
        check(attached["final_positions"] == report["final_positions"], "the attached report differs")
        dt = float(metadata["formation.run"]["dt"])
        n = report["n"]
        steps, keyframes, counts = [], [], {}
        everything = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            data = json.loads(message.data)
            errors = sorted(validators[channel.id].iter_errors(data), key=str)
            check(not errors, f"{channel.topic} seq {message.sequence}: {errors[:1]}")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in ("/replay/step", "/replay/keyframe"):
                check(message.sequence == data["tick"], f"{channel.topic}: sequence {message.sequence} tick {data['tick']}")
                check(message.log_time == round(data["tick"] * dt * 1e9), f"{channel.topic}: log_time {message.log_time} tick {data['tick']}")
            if channel.topic == "/replay/step":
                steps.append(data)
            elif channel.topic == "/replay/keyframe":
                keyframes.append(data)
            everything.append((channel, message))
    ticks = report["ticks"]
    # The step that counts per tick: the latest epoch's.
    counting = {}
    for s in steps:
        check(len(s["agents"]) == n, f"step {s['tick']}: {len(s['agents'])} agents")
        for i, a in enumerate(s["agents"]):
            check(a["id"] == i + 1 and a["status"] in STATUSES, f"step {s['tick']}: {a}")
            if a["status"] != "used":
                check(a["u"] == [0, 0] and a["answered_tick"] is None, f"held with a command: {s['tick']} {a}")
        old = counting.get(s["tick"])
        if old is None or old["epoch"] <= s["epoch"]:
            counting[s["tick"]] = s
    check(sorted(counting) == list(range(ticks)), f"steps of ticks {min(counting, default=None)}..{max(counting, default=None)} for {ticks} ticks")
    repeated = len(steps) - len(counting)
    epochs = sorted({s["epoch"] for s in steps})
    check(epochs == list(range(report["faults"]["plant_restarts"] + 1)), f"epochs {epochs}, plant restarts {report['faults']['plant_restarts']}")
    # Held ranges, as the report gives them.
    for i, agent in enumerate(report["agents"]):
        held = [k for k in range(ticks) if counting[k]["agents"][i]["status"] != "used"]
        check(ranges(held) == agent["held"], f"agent {i + 1}: held {ranges(held)} in the recording, {agent['held']} in the report")
    # Keyframes: tick 0, each epoch's first tick, the end.
    keyframes.sort(key=lambda k: (k["tick"], k["epoch"]))
    check(keyframes[0]["tick"] == 0 and keyframes[0]["epoch"] == 0, f"first keyframe {keyframes[0]['tick']}")
    check(keyframes[-1]["tick"] == ticks, f"last keyframe {keyframes[-1]['tick']}, {ticks} ticks")
    for e in epochs[1:]:
        first = min(s["tick"] for s in steps if s["epoch"] == e)
        check(any(k["tick"] == first and k["epoch"] == e for k in keyframes), f"no keyframe of epoch {e} at tick {first}")
    # Python's float64 replay from the first keyframe.
    p = [list(map(float, xy)) for xy in keyframes[0]["positions"]]
    for k in range(ticks):
        for pi, a in zip(p, counting[k]["agents"]):
            pi[0] += dt * a["u"][0]
            pi[1] += dt * a["u"][1]
        for kf in keyframes:
            if kf["tick"] == k + 1:
                check([list(map(bits, xy)) for xy in kf["positions"]] == [list(map(bits, xy)) for xy in p], f"keyframe of tick {k + 1} (epoch {kf['epoch']}) differs from the replay")
    final = [list(map(bits, xy)) for xy in report["final_positions"]]
    check([list(map(bits, xy)) for xy in p] == final, "the replay's final positions differ from the report's")
    print(json.dumps({
        "ok": True,
        "compression": compression,
        "ticks": ticks,
        "steps": len(steps),
        "repeated": repeated,
        "epochs": epochs,
        "keyframes": [[k["tick"], k["epoch"]] for k in keyframes],
        "counts": counts,
    }))


if __name__ == "__main__":
    main()
