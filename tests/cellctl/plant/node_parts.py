"""The npm parts of the OPC UA tests, fetched once into an ignored folder.

``node-opcua-nodesets`` ships the official PackML model
(``nodesets/Opc.Ua.PackML.NodeSet2.xml``) that the server loads; ``node-opcua``
is the independent client (tests/cellctl/plant/packml_client.js).  Both go to
``.cache/plant-node`` under the repository (``npm install --prefix``), never
into the repository's files; ``CELLCTL_PACKML_NODESET`` points at another copy
of the model.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
FOLDER = REPO / ".cache" / "plant-node"
PACKAGES = ("node-opcua@2.182.2", "node-opcua-nodesets@2.182.0")
NODESET = FOLDER / "node_modules" / "node-opcua-nodesets" / "nodesets" / "Opc.Ua.PackML.NodeSet2.xml"
CLIENT = REPO / "tests" / "cellctl" / "plant" / "packml_client.js"


def ensure() -> tuple[Path, Path] | str:
    """``(nodeset, node_modules)``, fetching them first if need be; else why not (a skip reason)."""
    nodeset = Path(os.environ.get("CELLCTL_PACKML_NODESET") or NODESET)
    modules = FOLDER / "node_modules"
    if nodeset.is_file() and (modules / "node-opcua").is_dir():
        return nodeset, modules
    if not (shutil.which("npm") and shutil.which("node")):
        return "needs node and npm (node-opcua, node-opcua-nodesets from npm)"
    FOLDER.mkdir(parents=True, exist_ok=True)
    with open(FOLDER / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one fetch when several runs start at once
        if not (nodeset.is_file() and (modules / "node-opcua").is_dir()):
            # Bounded retries: an offline host skips these tests within a minute instead of hanging.
            try:
                done = subprocess.run(["npm", "install", "--prefix", str(FOLDER), "--no-audit", "--no-fund",
                                       "--no-save", "--fetch-retries=1", "--fetch-timeout=30000", *PACKAGES],
                                      capture_output=True, text=True, timeout=600)
            except subprocess.TimeoutExpired:
                return f"npm install {' '.join(PACKAGES)} took over 600 s"
            if done.returncode != 0:
                last = (done.stderr.strip().splitlines() or ["no message"])[-1]
                return f"npm install {' '.join(PACKAGES)} failed: {last}"
    if not nodeset.is_file():
        return f"{nodeset}: not in node-opcua-nodesets"
    return nodeset, modules
