"""YAML writing shared by the calibration and capture files."""

from __future__ import annotations

import numpy as np
import yaml

from .atomic import write_text


def _plain(o):
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float):
        return float(f"{o:.12g}")
    return o


class _Dumper(yaml.SafeDumper):
    pass


def _repr_list(dumper, data):
    # Short lists of numbers (vectors, matrix rows) read best on one line.
    flow = len(data) <= 6 and all(isinstance(v, (int, float)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _repr_list)


def dump_yaml(data, header: str = "") -> str:
    text = yaml.dump(_plain(data), Dumper=_Dumper, sort_keys=False, width=100)
    return (header if header.endswith("\n") or not header else header + "\n") + text


def write_yaml(path, data, header: str = ""):
    write_text(path, dump_yaml(data, header))
