"""The simulated runs' configuration (sim_backends/harness/configs.py) against the cell PC's units."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from sim_backends.harness.configs import STREAMER_PRIORITY, run_config, streamer_socket
from sim_backends.run import RunOptions

REPO = Path(__file__).resolve().parents[2]


def test_the_spawned_streamer_asks_for_the_priority_its_unit_grants(tmp_path):
    unit = (REPO / "systemd" / "cellctl-streamer.service").read_text()
    granted = {key: int(value) for key, value in re.findall(r"^(CPUSchedulingPriority|LimitRTPRIO)=(\d+)$", unit, re.M)}
    assert granted == {"CPUSchedulingPriority": STREAMER_PRIORITY, "LimitRTPRIO": STREAMER_PRIORITY}
    data = yaml.safe_load(run_config(RunOptions(config=REPO / "config" / "cell.sim.yaml"), tmp_path).read_text())
    streamer = data["servo"]["streamer"]
    assert data["servo"]["backend"] == "streamer"
    assert (streamer["spawn"], streamer["realtime_priority"]) == (True, STREAMER_PRIORITY)
    assert streamer["socket"] == str(streamer_socket(tmp_path))
    assert data["sim"]["hardware_priority"] == STREAMER_PRIORITY  # the simulated drives and plant beside it
