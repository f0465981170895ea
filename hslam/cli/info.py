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


_SHOWN_APART = ("skipped", "laser_offset", "scan_rate_hz", "range_min", "no_return_m", "message_range_limits",
                "no_return_found_m")


def _m(values) -> str:
    return ", ".join(f"{v:g}" for v in values) or "none"


def _table(info: dict) -> str:
    rows = [(k, info[k]) for k in ("path", "format", "scans", "beams", "duration_s", "has_odometry", "has_poses")]
    rows += [(k, v) for k, v in info.items() if k not in dict(rows) and k not in _SHOWN_APART]
    rows[4] = ("duration_s", f"{info['duration_s']:.3f}")
    rate = info.get("scan_rate_hz")
    rows.append(("scan rate", "unknown (fewer than two stamps)" if rate is None else f"{rate:.2f} Hz (median)"))
    limits = f"range_min {_m(info.get('range_min', []))} m; no-return at >= {_m(info.get('no_return_m', []))} m"
    if info.get("no_return_found_m") is not None:
        limits += " (the log's no-return value, found in it: reader.detect_no_return)"
    if info.get("message_range_limits"):
        limits += " (messages: " + "; ".join(f"range_min {a:g} m, range_max {b:g} m"
                                            for a, b in info["message_range_limits"]) + ")"
    rows.append(("range limits", limits))
    for k, o in enumerate(info.get("laser_offset", [])):
        where = o.get("chain") or o.get("source", "")
        if o.get("source") == "none":
            where = f"none: '{o.get('frame')}' not connected to '{o.get('base_frame')}'"
        elif o.get("source") in ("/tf_static", "/tf"):
            where = f"{o['source']} {where}"
        flip = ", upside down: beam angles negated" if o.get("upside_down") else ""
        rows.append(("laser offset" if k == 0 else "", f"x {o['x']:.3f} m, y {o['y']:.3f} m, "
                                                       f"theta {o['theta_deg']:.2f} deg{flip} ({where})"))
    # the reader's "note KIND" counts are records kept as they are (with a warning), not skipped ones
    skipped = {k: v for k, v in info["skipped"].items() if not k.startswith("note ")}
    noted = {k[len("note "):]: v for k, v in info["skipped"].items() if k.startswith("note ")}
    width = max(len(k) for k in [k for k, _ in rows] + [f"  {k}" for k in [*skipped, *noted]])
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append(f"{'skipped':<{width}}  {'' if skipped else 'none'}".rstrip())
    lines += [f"{'  ' + k:<{width}}  {v}" for k, v in skipped.items()]
    if noted:
        lines.append("kept, with a warning")
        lines += [f"{'  ' + k:<{width}}  {v}" for k, v in noted.items()]
    return "\n".join(lines)
