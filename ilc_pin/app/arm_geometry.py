"""The arm's visual geometry for the viewer: its URDF visuals, or a skeleton of primitives.

Pinocchio and coal only; :mod:`ilc_pin.app.viewer` hands the geometry to Meshcat.
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from ..experiment.inputs import mesh_files
from ..experiment.limits import MAX_MESH_BYTES
from ..model.arm import Arm
from .kept import kept


class ArmGeometry:
    """The arm's visual geometry and how chain configurations place it.

    Geometry hangs on the full URDF model (locked joints at their locked
    values), so grippers and other off-chain links are drawn too. Without
    usable visuals it falls back to a skeleton on the chain itself.

    Attributes:
        model: Model the geometry is attached to.
        visual: Its visual geometry.
        skeleton: True if the URDF visuals were not usable.
    """

    @classmethod
    def of(cls, arm: Arm) -> ArmGeometry:
        """The arm's geometry, loaded once per arm; what loading it warned is warned at each use.

        Loading a URDF's meshes is most of a page's cost (0.5 s of the
        Panda's 0.7 s), and the same for every page of the arm: the output
        process loads it while the trials run (:mod:`ilc_pin.app.output_workers`).
        """

        def load() -> tuple[ArmGeometry, list[Warning | str]]:
            with warnings.catch_warnings(record=True) as heard:
                warnings.simplefilter("always")
                geometry = cls(arm)
            return geometry, [w.message for w in heard]

        geometry, messages = kept(_LOADED, arm, load)
        for message in messages:
            warnings.warn(message, stacklevel=3)
        return geometry

    def __init__(self, arm: Arm):
        self.arm = arm
        self.skeleton = False
        loaded = self._urdf_visuals(arm)
        if loaded is None:
            self.skeleton = True
            self.model, self.visual = arm.model, skeleton_geometry(arm)
        else:
            self.model, self.visual = loaded
        self.data = self.model.createData()
        self.visual_data = pin.GeometryData(self.visual)
        self._q = pin.neutral(self.model)
        self._chain_index = []  # (index in arm q, index in model q)
        for jid in range(1, arm.model.njoints):
            target = self.model.getJointId(arm.model.names[jid])
            self._chain_index.append((arm.model.joints[jid].idx_q, self.model.joints[target].idx_q))
        for name, value in arm.locked_joints.items():
            if np.isfinite(value) and self.model.existJointName(name):
                self._q[self.model.joints[self.model.getJointId(name)].idx_q] = value

    @staticmethod
    def _urdf_visuals(arm: Arm) -> tuple[pin.Model, pin.GeometryModel] | None:
        if arm.urdf_text is None:
            return None
        text = arm.urdf_text
        large = _large_mesh(arm)
        if large is not None:
            warnings.warn(
                f"{arm.source}: the mesh {large} is larger than {MAX_MESH_BYTES // 2**20} MiB, "
                "the most the viewer reads; drawing a skeleton instead",
                stacklevel=3,
            )
            return None
        full = pin.buildModelFromXML(text)
        dirs = [str(p) for p in arm.package_dirs]
        try:
            visual = pin.buildGeomFromUrdfString(full, text, pin.GeometryType.VISUAL, None, dirs)
        except (RuntimeError, ValueError) as e:
            warnings.warn(
                f"{arm.source}: visual geometry not loaded ({e}); drawing a skeleton instead. "
                "If its meshes use package:// URIs, name the folder that holds their "
                "package: --package-dir DIR on the command line, package_dirs=[DIR] in Python.",
                stacklevel=3,
            )
            return None
        if visual.ngeoms == 0:
            return None
        return full, visual

    def placements(self, q: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """(name, 4×4 transform with mesh scale) of every visual at chain configuration ``q``."""
        full = self._q.copy()
        for i_arm, i_model in self._chain_index:
            full[i_model] = q[i_arm]
        pin.forwardKinematics(self.model, self.data, full)
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
        out = []
        for k, obj in enumerate(self.visual.geometryObjects):
            T = self.visual_data.oMg[k].homogeneous.copy()
            T[:3, :3] = T[:3, :3] @ np.diag(obj.meshScale)  # as Pinocchio's viewer scales meshes
            out.append((obj.name, T))
        return out


_LOADED: dict[int, tuple[ArmGeometry, list[Warning | str]]] = {}
"""The geometry :meth:`ArmGeometry.of` loaded for each arm alive, and what loading it warned."""


def _large_mesh(arm: Arm) -> Path | None:
    """The first mesh of the arm's URDF larger than :data:`~.limits.MAX_MESH_BYTES`, or None."""
    if arm.source is None:
        return None
    for path in mesh_files(Path(arm.source), list(arm.package_dirs)):
        with contextlib.suppress(OSError):
            if path.stat().st_size > MAX_MESH_BYTES:
                return path
    return None


def skeleton_geometry(arm: Arm) -> pin.GeometryModel:
    """Cylinders from each joint to the next (and to the end effector), spheres at joints."""
    model, data = arm.model, arm.model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    pin.updateFramePlacements(model, data)
    geometry = pin.GeometryModel()
    tip = arm.ee_frame_id
    children = {model.parents[j]: j for j in range(1, model.njoints)}
    for jid in range(1, model.njoints):
        start = data.oMi[jid]
        end = data.oMi[children[jid]] if jid in children else data.oMf[tip]
        offset = start.actInv(end).translation  # next joint in this joint's frame
        length = float(np.linalg.norm(offset))
        joint_ball = pin.GeometryObject(f"joint{jid}", jid, pin.SE3.Identity(), coal.Sphere(0.03))
        joint_ball.meshColor = np.array([0.3, 0.3, 0.3, 1.0])
        geometry.addGeometryObject(joint_ball)
        if length < 1e-6:
            continue
        axis = offset / length
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis).matrix()
        placement = pin.SE3(rotation, 0.5 * offset)
        link = pin.GeometryObject(f"link{jid}", jid, placement, coal.Cylinder(0.02, length))
        link.meshColor = np.array([0.2, 0.4, 0.8, 1.0])
        geometry.addGeometryObject(link)
    return geometry
