"""From a rig config's nominal placement to a calibration (the simulator's truth)."""

from __future__ import annotations

import numpy as np

from ..config import DeviceConfig, RigConfig
from ..models import Calibration, Device, invert_transform, make_transform, rotation_xyz_deg


def T_rig_device(dev: DeviceConfig) -> np.ndarray:
    """Placement of a device in the rig frame (projector centre at the origin)."""
    return make_transform(rotation_xyz_deg(*dev.rotation_deg), dev.position_mm)


def nominal_calibration(rig: RigConfig, water=None) -> Calibration:
    """The rig's exact geometry as a Calibration in camera 1's frame."""
    T_rig_cam1 = T_rig_device(rig.cameras[0])
    T_cam1_rig = invert_transform(T_rig_cam1)
    devices = {}
    for dev, kind in [(rig.cameras[0], "camera"), (rig.cameras[1], "camera"),
                      (rig.projector, "projector")]:
        K = np.array([[dev.fx, 0, dev.cx], [0, dev.fy, dev.cy], [0, 0, 1.0]])
        T = T_cam1_rig @ T_rig_device(dev)
        if dev.name == "cam1":
            T = np.eye(4)
        devices[dev.name] = Device(dev.name, dev.width, dev.height, K, np.array(dev.distortion),
                                   T, kind=kind, serial=dev.serial)
    return Calibration(devices=devices, water=dict(water or {}), source="simulator-truth")
