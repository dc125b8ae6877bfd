"""``cellctl io`` shows the inputs (E-stop chain, door, air pressure, vacuum),
not only the outputs; the daemon's reply is the shape of
:meth:`cellctl.cell.devices.CellDevices.read_io` (a stand-in client here)."""

from __future__ import annotations

from cellctl.cli import main, ops

REPLY = {"io": {"dry_run": False,
                "outputs": {"valve_1": True, "compressor": True},
                "inputs": {"vacuum": [True, False, False, False], "air_pressure_ok": False, "estop_healthy": False,
                           "door_closed": True, "start_button": False, "reset_button": False,
                           "signals": {"vacuum_1": True, "spare_7": True}}}}


class Client:
    def __init__(self, path):
        self.path = path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def call(self, request):
        assert request == {"cmd": "io"}
        return REPLY


def test_io_shows_the_inputs_in_words(monkeypatch, capsys):
    monkeypatch.setattr(ops, "ControlClient", Client)
    monkeypatch.setattr(ops.console, "width", 120)
    main(["io", "--socket", "/x.sock"])
    out = capsys.readouterr().out
    rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:4]]
            for line in out.splitlines() if line.count("│") >= 3}
    assert rows["estop_healthy"] == ["0", "E-stop chain OPEN"]
    assert rows["door_closed"] == ["1", "door closed"]
    assert rows["air_pressure_ok"] == ["0", "air pressure LOW"]
    assert rows["vacuum_1"] == ["1", "holds"] and rows["vacuum_2"] == ["0", "-"]
    assert rows["spare_7"][0] == "1"
    assert rows["valve_1"][0] == "1"


def test_status_text_names_the_inputs(monkeypatch):
    text = ops._inputs_text(REPLY["io"]["inputs"])
    assert text == "E-stop chain OPEN, door closed, air pressure LOW, vacuum on pad(s) 1"
