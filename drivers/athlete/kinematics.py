"""The limb chain of ``limb.json``: standard DH rows, tool and base transforms, joint limits, gripper, demo motion.

The default file describes an illustrative 6-DOF limb of plausible size;
it is NOT the kinematics of JPL's ATHLETE (none are public). Point
``load_chain`` at another file with the same fields to use real values.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from drivers.dh import Chain, dh_tool
from drivers.motion import JointMotion, demo

DEFAULT_CHAIN = Path(__file__).with_name("limb.json")


def _number(doc: dict, key: str, where: str, default: float | None = None) -> float:
    value = doc.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def chain_from_dict(doc: dict[str, Any], where: str = "limb") -> Chain:
    """A :class:`~drivers.dh.Chain` from the parsed JSON document; errors name the field."""
    joints = doc.get("joints")
    if not isinstance(joints, list) or not joints:
        raise ValueError(f"{where}.joints: expected a non-empty list of joints")
    rows, lower, upper, names = [], [], [], []
    for i, j in enumerate(joints):
        w = f"{where}.joints[{i}]"
        if not isinstance(j, dict):
            raise ValueError(f"{w}: expected an object")
        rows.append([np.pi * _number(j, "alpha_pi", w), _number(j, "a", w), _number(j, "d", w)])
        lower.append(_number(j, "lower", w))
        upper.append(_number(j, "upper", w))
        names.append(str(j.get("name", f"joint{i + 1}")))
    tool = doc.get("tool", {})
    tool_T = dh_tool(np.pi * _number(tool, "alpha_pi", f"{where}.tool", 0.0), _number(tool, "a", f"{where}.tool", 0.0),
                     _number(tool, "d", f"{where}.tool", 0.0), np.pi * _number(tool, "theta_pi", f"{where}.tool", 0.0))
    base = np.asarray(doc.get("base", np.eye(4)), dtype=float)
    if base.shape != (4, 4):
        raise ValueError(f"{where}.base: expected a 4x4 matrix, got shape {base.shape}")
    return Chain(np.array(rows), tool_T, np.array(lower), np.array(upper), tuple(names), base)


def load_chain(path: str | Path | None = None) -> Chain:
    """The limb chain from ``path`` (default ``drivers/athlete/limb.json``)."""
    path = Path(path) if path else DEFAULT_CHAIN
    return chain_from_dict(json.loads(path.read_text()), str(path))


def has_gripper(path: str | Path | None = None) -> bool:
    """Whether the limb of ``path`` (default ``limb.json``) ends in a gripper (its ``"gripper"`` field)."""
    path = Path(path) if path else DEFAULT_CHAIN
    value = json.loads(path.read_text()).get("gripper", False)
    if not isinstance(value, bool):
        raise ValueError(f"{path}.gripper: expected true or false, got {value!r}")
    return value


def demo_motion(path: str | Path | None = None, **kwargs) -> JointMotion:
    """The simulator's default motion: ``ready + s(t) · swing`` from the chain file."""
    path = Path(path) if path else DEFAULT_CHAIN
    doc = json.loads(path.read_text())
    return demo(np.asarray(doc["ready"], dtype=float), np.asarray(doc["swing"], dtype=float), **kwargs)
