"""The launcher's configuration: one YAML file in the ROS 2 parameter-file format.

Each top-level key is a node name. Beside the usual ``ros__parameters`` a node may carry a
``launch`` block saying how to start it::

    store:
      launch:
        node: cityar_store.store_node   # Python module, run as `python -m MODULE`
        args: []                        # extra command-line arguments before --ros-args
        remap: {/in: /phone/imu/data_raw}
        respawn: true                   # restart when it dies (default true)
        max_restarts: 5                 # then it has failed for good
        required: false                 # when it ends, the whole launch stops
      ros__parameters:
        db: out/city.sqlite

Only ``ros__parameters`` is handed to the node (as its own parameter file), so the node sees a
standard ROS 2 parameter file.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from cityar_tracker.errors import TrackerError


@dataclass(frozen=True)
class NodeSpec:
    """How to start one node."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    remap: dict[str, str] = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    respawn: bool = True
    max_restarts: int = 5
    required: bool = False


_LAUNCH_KEYS = {"node", "args", "remap", "respawn", "max_restarts", "required"}


def load_config(path: Path) -> list[NodeSpec]:
    """Parse a launch YAML; raises TrackerError naming the file and the node on bad input."""
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as err:
        raise TrackerError(f"cannot read launch config {path}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise TrackerError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(doc, dict) or not doc:
        raise TrackerError(f"{path}: expected a mapping of node name -> node settings")
    return [_node_spec(path, name, body) for name, body in doc.items()]


def _node_spec(path: Path, name: object, body: object) -> NodeSpec:
    where = f"{path}: node {name!r}"
    if not isinstance(name, str) or not name.replace("_", "").isalnum():
        raise TrackerError(f"{where}: a node name is letters, digits and '_'")
    if not isinstance(body, dict):
        raise TrackerError(f"{where}: expected a mapping with 'launch' and 'ros__parameters'")
    unknown = set(body) - {"launch", "ros__parameters"}
    if unknown:
        raise TrackerError(f"{where}: unknown keys {sorted(unknown)}")
    launch = body.get("launch") or {}
    params = body.get("ros__parameters") or {}
    if not isinstance(launch, dict) or "node" not in launch:
        raise TrackerError(f"{where}: 'launch.node' (the Python module to run) is required")
    if set(launch) - _LAUNCH_KEYS:
        raise TrackerError(f"{where}: unknown launch keys {sorted(set(launch) - _LAUNCH_KEYS)}")
    if not isinstance(params, dict):
        raise TrackerError(f"{where}: 'ros__parameters' must be a mapping")
    args = launch.get("args") or []
    remap = launch.get("remap") or {}
    if not isinstance(args, list) or not isinstance(remap, dict):
        raise TrackerError(f"{where}: 'args' is a list and 'remap' a mapping")
    return NodeSpec(
        name=name,
        module=str(launch["node"]),
        args=tuple(str(a) for a in args),
        remap={str(k): str(v) for k, v in remap.items()},
        parameters=params,
        respawn=bool(launch.get("respawn", True)),
        max_restarts=int(launch.get("max_restarts", 5)),
        required=bool(launch.get("required", False)),
    )


def with_sim_time(specs: list[NodeSpec]) -> list[NodeSpec]:
    """Every node with the ROS parameter ``use_sim_time`` true: its ROS clock (``get_clock()``,
    ``create_timer``) follows `/clock`, which ``cityar play --clock`` publishes from a bag."""
    return [replace(s, parameters={**s.parameters, "use_sim_time": True}) for s in specs]


# The module of the node whose ``lod`` parameter is the graph's LOD choice.
STORE_NODE_MODULE = "cityar_store.store_node"


def with_store_lod(specs: list[NodeSpec], max_lod: int | None) -> list[NodeSpec]:
    """Every store node with the LOD choice ``max_lod`` (0-4: each object at its highest LOD up
    to it; None: at its highest, the store node's ``lod`` -1). TrackerError for an LOD outside
    0-4, or an LOD asked of a graph without a store node."""
    if max_lod is not None and not 0 <= max_lod <= 4:
        raise TrackerError(f"LOD {max_lod}: 0-4, or none for each object's highest")
    if max_lod is not None and not any(s.module == STORE_NODE_MODULE for s in specs):
        raise TrackerError(
            f"an LOD was asked for, but no node of the graph runs {STORE_NODE_MODULE}"
        )
    lod = -1 if max_lod is None else max_lod
    return [
        replace(s, parameters={**s.parameters, "lod": lod}) if s.module == STORE_NODE_MODULE else s
        for s in specs
    ]
