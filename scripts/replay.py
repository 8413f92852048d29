"""Rebuild a run's episode files from its bag alone (the OUT/bag/ of a `launch_swarm.py --record` run).

    python scripts/replay.py runs/swarm/bag --out runs/swarm_replay [--overwrite]

Reads the bag with rosbags, decoding with the message definitions the bag embeds, takes the run's
config from the bag's metadata (custom_data ``coverage.config_toml``: the config.toml every node of
the run read, with its run id), and feeds /world/info, /coverage/costs and /coverage/dual_weights, in
the order the bag recorder received them, to the recorder's own core (world_sim/recorder.py:
RecorderCore validates them, EpisodeFiles writes the rows, exactly as the recorder node does).  OUT
gets config.toml, episode.csv, episode.json and episode_exact.jsonl as the recorder wrote them in the
run, episode.png (the launcher's plot) and replay_summary.json (messages read per topic, rows, the
input the core dropped, messages that did not decode).  Every other topic stays in the bag: open it
with `ros2 bag info` / `ros2 bag play` or Foxglove.

The bag, its metadata and OUT are checked before anything is written; a missing, truncated or corrupt
bag, or one that is not a recording of this stack, is one line and exit code 2, and nothing is written
(the files are built in a temporary folder beside OUT and moved into it at the end).  A non-empty OUT
is refused unless --overwrite is given; --overwrite replaces the files replay writes and leaves every
other file in OUT alone (so OUT may be the run folder itself).  --out defaults to a folder ``replay``
beside the bag.

Where a run's recorder chose between messages by arrival (two different costs for one step: the
first wins), the bag's order is its own reader's, which may differ from the recorder's; without such
conflicting input the replay equals the recorder's files byte for byte.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import tomllib
from collections import Counter
from pathlib import Path

from world_sim import bag as bagmod
from world_sim.atomic_file import folder_problem, write_json_atomic
from world_sim.config import ConfigError, config_from_dict
from world_sim.recorder import EpisodeFiles, RecorderCore

# What the recorder subscribes to (world_sim/recorder_node.py), with the type it expects.
FED = {"/world/info": "coverage_interfaces/msg/WorldInfo", "/coverage/costs": "coverage_interfaces/msg/CoverageCosts",
       "/coverage/dual_weights": "coverage_interfaces/msg/DualWeights"}
OUTPUTS = ("config.toml", "episode.csv", "episode.json", "episode_exact.jsonl", "episode.png", "replay_summary.json")


class ReplayError(RuntimeError):
    """Bad options or input: one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", help="the bag folder (OUT/bag of a --record run: metadata.yaml + bag.mcap)")
    ap.add_argument("--out", default=None, help="folder for the rebuilt files (default: 'replay' beside the bag)")
    ap.add_argument("--overwrite", action="store_true", help="replace the files replay writes in a non-empty --out")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--render", action="store_true", help="then draw OUT/world.png from the rebuilt files")
    ap.add_argument("--animate", action="store_true", help="then also the animation (implies --render)")
    return ap


def read_metadata(bag: Path) -> dict:
    """The bag's rosbag2 metadata (metadata.yaml), checked to be a closed recording of this stack."""
    import yaml
    if not bag.exists():
        raise ReplayError(f"'{bag}' does not exist")
    if not bag.is_dir():
        raise ReplayError(f"'{bag}' is not a bag folder (give the folder that holds metadata.yaml)")
    meta = bag / "metadata.yaml"
    if not meta.is_file():
        raise ReplayError(f"'{bag}' has no metadata.yaml: not a rosbag2, or its recorder was killed before it "
                          f"closed the bag")
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        custom = info.get("custom_data") or {}
        config_text = custom.get(bagmod.CONFIG_KEY)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        raise ReplayError(f"'{meta}' is not rosbag2 metadata: {type(exc).__name__}: {exc}") from None
    if not isinstance(config_text, str):
        raise ReplayError(f"'{bag}' is not a recording of this stack: its metadata has no custom_data "
                          f"{bagmod.CONFIG_KEY}")
    return {"info": info, "custom": custom, "config_text": config_text}


def parse_config(meta: dict):
    try:
        cfg = config_from_dict(tomllib.loads(meta["config_text"]))
    except (tomllib.TOMLDecodeError, ConfigError) as exc:
        raise ReplayError(f"the bag's config ({bagmod.CONFIG_KEY}) is not valid: {exc}") from None
    if not cfg.runtime.run_id or str(cfg.runtime.run_id) != str(meta["custom"].get(bagmod.RUN_ID_KEY)):
        raise ReplayError(f"the bag's config has run id {cfg.runtime.run_id}, its metadata says "
                          f"{meta['custom'].get(bagmod.RUN_ID_KEY)!r}")
    return cfg


def check_out(out: Path, bag: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ReplayError(f"--out '{out}' is a file, not a folder")
    if out.resolve() == bag.resolve() or bag.resolve() in out.resolve().parents:
        raise ReplayError(f"--out '{out}' lies inside the bag '{bag}'")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ReplayError(f"--out '{out}' holds files; give --overwrite to replace the files replay writes")
    if (why := folder_problem(out)) is not None:
        raise ReplayError(f"--out: {why}")


def open_reader(bag: Path):
    """rosbags' reader over the bag, with the types the bag embeds (their hashes checked by rosbags)."""
    from rosbags.highlevel import AnyReader
    reader = AnyReader([bag])
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - any failure to parse the file is bad input, one line
        raise ReplayError(f"'{bag}' is not a readable rosbag2: {type(exc).__name__}: {exc}") from None
    for c in reader.connections:
        if c.topic in FED and c.msgtype != FED[c.topic]:
            reader.close()
            raise ReplayError(f"'{bag}': {c.topic} has type {c.msgtype}, the recorder reads {FED[c.topic]}")
    return reader


def replay_into(reader, cfg, folder: Path, progress: bool) -> dict:
    """Feed the recorder's core from the bag in recorded order; writes the episode files into ``folder``."""
    from rosbags.highlevel import AnyReaderError
    from tqdm import tqdm
    core = RecorderCore(cfg, cfg.runtime.run_id)
    files = EpisodeFiles(folder, cfg)
    handlers = {"/world/info": core.on_info, "/coverage/costs": core.on_costs, "/coverage/dual_weights": core.on_weights}
    conns = [c for c in reader.connections if c.topic in handlers]
    read, undecodable = Counter(), Counter()
    bar = tqdm(total=sum(c.msgcount for c in conns), desc="replay", unit="msg", disable=not progress)
    try:
        for conn, _t_ns, raw in reader.messages(connections=conns):
            bar.update()
            read[conn.topic] += 1
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except AnyReaderError:
                undecodable[conn.topic] += 1       # rclpy would not have handed it to the recorder either
                continue
            handlers[conn.topic](msg)              # validated there: a rejection is counted, never raised
            files.write(core)
    except ReplayError:
        raise
    except Exception as exc:  # noqa: BLE001 - a broken chunk or record mid-file: bad input, one line
        raise ReplayError(f"the bag is corrupt: {type(exc).__name__}: {exc}") from None
    finally:
        bar.close()
        files.close()
    return core.summary() | {"messages_read": dict(sorted(read.items())), "undecodable": dict(undecodable),
                             "done": core.done}


def replay(bag: Path, out: Path, overwrite: bool = False, progress: bool = True) -> dict:
    """Check everything, rebuild the files in a temporary folder beside ``out``, then move them in."""
    meta = read_metadata(bag)
    cfg = parse_config(meta)
    check_out(out, bag, overwrite)
    reader = open_reader(bag)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.replay-", dir=out.parent))
    try:
        try:
            summary = replay_into(reader, cfg, tmp, progress)
        finally:
            reader.close()
        if not summary["rows_written"]:
            raise ReplayError(f"'{bag}' holds no complete episode row of run {cfg.runtime.run_id} (its "
                              f"/world/info, costs and dual weights): nothing to rebuild")
        (tmp / "config.toml").write_text(meta["config_text"])
        summary |= {"bag": str(bag), "bag_messages": int(meta["info"].get("message_count", 0))}
        from world_sim.run_log import plot_run
        plot_run(tmp / "episode.csv", tmp / "episode.png", f"replay of {bag}: N={cfg.robots.num_robots}, "
                 f"seed {cfg.episode.seed}, run id {cfg.runtime.run_id}")
        write_json_atomic(tmp / "replay_summary.json", summary)
        out.mkdir(parents=True, exist_ok=True)
        for name in OUTPUTS:                      # an earlier replay's files go, the rest of OUT stays
            (out / name).unlink(missing_ok=True)
            if (tmp / name).exists():
                os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary | {"out": str(out)}


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:                  # argparse printed its one line
        return 2 if exc.code else 0
    bag = Path(args.bag)
    out = Path(args.out) if args.out else bag.absolute().parent / "replay"
    try:
        s = replay(bag, out, args.overwrite, progress=not args.no_progress)
    except ReplayError as exc:
        print(f"replay: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    drawn = {}
    if args.render or args.animate:            # the bag alone: the rebuilt folder is all the renderer reads
        from scripts.render import render_folder
        drawn = render_folder(s["out"], animate=args.animate, progress=not args.no_progress)
    print(f"rows={s['rows_written']} last_step={s['last_step']} done={s['done']} rejected={s['rejected']} "
          f"undecodable={sum(s['undecodable'].values())} out={s['out']}"
          + "".join(f" {k}={drawn[k]}" for k in ("world", "animation") if k in drawn))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
