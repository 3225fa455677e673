"""MuJoCo model -> meshes, one part per visual geom, grouped by body (pure functions of `mj_model`).

Built once per env; per frame only body poses (`xpos`, `xquat`) change. Geoms of mocap
bodies (the Fetch crosshair that drives the gripper) are left out, as are fully
transparent geoms. Textures are not converted: each geom gets the colour MuJoCo's
renderer gives it (`geom_rgba`), so a part is one mesh with one colour and opacity.

We evaluated `mjviser` (PyPI, 0.0.14): it renders Fetch models fine but brings a full
viewer GUI of its own and one scene for all clients. The lab needs per-client scenes
and only static meshes plus poses, which these ~100 lines do.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

PLANE_HALF_SIZE = 1.0  # MuJoCo planes are infinite when size is 0; draw a finite patch


#: MuJoCo's default geom rgba; a geom whose own rgba differs from it ignores its material's.
DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)


@dataclass(frozen=True)
class GeomPart:
    geom_id: int
    mesh: trimesh.Trimesh  # in the body frame
    rgba: np.ndarray  # (4,) in [0, 1], as `geom_rgba` says


@dataclass(frozen=True)
class BodyMesh:
    body_id: int
    name: str
    parts: tuple[GeomPart, ...]

    @property
    def geom_count(self) -> int:
        return len(self.parts)


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """The colour MuJoCo draws a geom with (XML reference, geom/rgba; `mjv_updateScene`).

    The geom's own rgba takes precedence over its material's whenever it differs
    from the default (0.5 0.5 0.5 1), or when there is no material. Fetch's arm links
    carry a white material but a blue rgba, so they are blue. Comparing in float32,
    as the model stores them, keeps "equal to the default" exact.
    """
    own = model.geom_rgba[g].astype(np.float32)
    mat = model.geom_matid[g]
    if mat < 0 or not np.array_equal(own, DEFAULT_GEOM_RGBA):
        return own.astype(np.float64)
    return model.mat_rgba[mat].astype(np.float64)


def geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The geom's shape in its own frame, or None for types that are not drawn."""
    size = model.geom_size[g]
    t = model.geom_type[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_PLANE:
        hx = size[0] if size[0] > 0 else PLANE_HALF_SIZE
        hy = size[1] if size[1] > 0 else PLANE_HALF_SIZE
        return trimesh.creation.box(extents=(2 * hx, 2 * hy, 1e-3))
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        m.apply_scale(size)
        return m
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=16)
    if t == G.mjGEOM_MESH:
        mid = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        verts = model.mesh_vert[v0 : v0 + nv]  # (nv, 3), already in the geom frame
        faces = model.mesh_face[f0 : f0 + nf]  # (nf, 3)
        return trimesh.Trimesh(vertices=verts.copy(), faces=faces.copy(), process=False)
    return None


def _pose_matrix(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat_wxyz)
    m[:3, :3] = mat.reshape(3, 3)
    m[:3, 3] = pos
    return m


def visual_geoms(model: mujoco.MjModel) -> list[int]:
    """Geoms that are drawn: not on a mocap body, not fully transparent."""
    out = []
    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        if model.body_mocapid[body] >= 0:
            continue  # the mocap crosshair
        if geom_rgba(model, g)[3] <= 0.0:
            continue
        out.append(g)
    return out


def body_meshes(model: mujoco.MjModel) -> list[BodyMesh]:
    """Per body with visual geoms, its geoms' shapes in the body frame and their colours."""
    per_body: dict[int, list[GeomPart]] = {}
    for g in visual_geoms(model):
        mesh = geom_mesh(model, g)
        if mesh is None:
            continue
        mesh.apply_transform(_pose_matrix(model.geom_pos[g], model.geom_quat[g]))
        per_body.setdefault(int(model.geom_bodyid[g]), []).append(GeomPart(g, mesh, geom_rgba(model, g)))
    out = []
    for body, parts in sorted(per_body.items()):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"
        out.append(BodyMesh(body, name, tuple(parts)))
    return out


def body_poses(data: mujoco.MjData, body_ids: np.ndarray) -> np.ndarray:
    """(B, 7) [x, y, z, qw, qx, qy, qz] world poses of the given bodies."""
    return np.concatenate([data.xpos[body_ids], data.xquat[body_ids]], axis=1)
