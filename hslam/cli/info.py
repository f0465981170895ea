"""``hslam info LOG``: what a log holds (scans, beams, duration, odometry, poses, skipped records)."""

from __future__ import annotations

import json


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="summarise a laser log (CARMEN, ROS1/ROS2 bag)",
                              description="Read a log once and summarise it.")
    p.add_argument("log", help="CARMEN log (.log, .clf, maybe gzipped), ROS1 .bag or ROS2 bag")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--format", choices=["auto", "carmen", "rosbag"], default="auto",
                   help="log format (default: guess from the content)")
    p.add_argument("--strict", action="store_true", help="fail at the first bad record instead of skipping it")
    p.add_argument("--scan-topic", default=None, help="bags: the LaserScan topic (default: the only one)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..io import ReaderConfig, open_log
    from .progress import LogProgress, wanted

    config = ReaderConfig(format=args.format, on_error="strict" if args.strict else "skip",
                          scan_topic=args.scan_topic)
    reader = open_log(args.log, config)
    with LogProgress(reader.path, config, enabled=wanted(args.quiet)) as bar:
        if bar.callback is not None:  # LogReader.info() iterates scans(): count them as they pass
            reader.scans = _counted(reader.scans, bar.callback)
        info = reader.info().to_json()
    print(json.dumps(info, indent=2) if args.json else _table(info))
    return 0


def _counted(scans, progress):
    def counted():
        for s in scans():
            progress(1)
            yield s
    return counted


def _table(info: dict) -> str:
    rows = [(k, info[k]) for k in ("path", "format", "scans", "beams", "duration_s", "has_odometry", "has_poses")]
    rows += [(k, v) for k, v in info.items() if k not in dict(rows) and k != "skipped"]
    rows[4] = ("duration_s", f"{info['duration_s']:.3f}")
    width = max(len(k) for k in [k for k, _ in rows] + [f"  {k}" for k in info["skipped"]])
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append(f"{'skipped':<{width}}  {'' if info['skipped'] else 'none'}".rstrip())
    lines += [f"{'  ' + k:<{width}}  {v}" for k, v in info["skipped"].items()]
    return "\n".join(lines)
