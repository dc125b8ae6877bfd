"""``python -m drivers.servo.streamer --config-json FILE|-``: run the servo streamer.

The servo section as JSON (what ``ServoConfig.model_dump_json()`` writes);
``cellctl streamer --config cell.yaml`` is the same process started from the
cell's file (the systemd unit's way).  Exit codes: 0 stopped by SIGTERM or
SIGINT, or no owner came back (``--exit-when-orphaned``); 1 the bus or the
socket could not be opened; 2 a bad configuration.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys

from pydantic import ValidationError

from drivers.errors import DriverError
from drivers.servo.config import ServoConfig


def run(config: ServoConfig, *, exit_when_orphaned: bool = False) -> int:
    """Start the streamer on ``config`` and serve until a signal; the exit code."""
    from drivers.servo.streamer.server import StreamerServer

    server = StreamerServer(config, exit_when_orphaned=exit_when_orphaned)

    def stop(signum, frame) -> None:
        server.shutdown()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        server.start()
    except (DriverError, OSError) as err:
        print(f"servo streamer: {err}", file=sys.stderr)
        server.close()
        return 1
    try:
        server.serve()
    finally:
        server.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drivers.servo.streamer", description=__doc__.splitlines()[0])
    parser.add_argument("--config-json", required=True, help="the servo section as JSON: a file, or - for stdin")
    parser.add_argument("--exit-when-orphaned", action="store_true",
                        help="exit once no owner has come back for streamer.orphan_hold_s")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    try:
        text = sys.stdin.read() if args.config_json == "-" else open(args.config_json, encoding="utf-8").read()
        config = ServoConfig.model_validate(json.loads(text))
    except (OSError, ValueError, ValidationError) as err:
        print(f"servo streamer: bad configuration: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    return run(config, exit_when_orphaned=args.exit_when_orphaned)


if __name__ == "__main__":
    sys.exit(main())
