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
    p.set_defaults(func=run)


def run(args) -> int:
    from ..io import ReaderConfig, open_log

    config = ReaderConfig(format=args.format, on_error="strict" if args.strict else "skip",
                          scan_topic=args.scan_topic)
    info = open_log(args.log, config).info().to_json()
    print(json.dumps(info, indent=2) if args.json else _table(info))
    return 0


def _table(info: dict) -> str:
    rows = [(k, info[k]) for k in ("path", "format", "scans", "beams", "duration_s", "has_odometry", "has_poses")]
    rows += [(k, v) for k, v in info.items() if k not in dict(rows) and k != "skipped"]
    rows[4] = ("duration_s", f"{info['duration_s']:.3f}")
    width = max(len(k) for k in [k for k, _ in rows] + [f"  {k}" for k in info["skipped"]])
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append(f"{'skipped':<{width}}  {'' if info['skipped'] else 'none'}".rstrip())
    lines += [f"{'  ' + k:<{width}}  {v}" for k, v in info["skipped"].items()]
    return "\n".join(lines)
