"""Foxglove scene messages as plain JSON-ready dicts (foxglove.SceneUpdate, JSON encoding),
so the MCAP writer and the live WebSocket view send the very same bytes.

Frame FRAME (local ENU: x east, y north, z up), units m, m/s, s. Times are
{"sec", "nsec"} of the file's clock. Pure: no I/O, no clock. Foxglove's conventions: an
arrow points along its pose's +x, a cylinder's axis is its pose's +z (top_scale 0 makes
it a cone with the apex at +z), a sphere's size is its diameter; a SceneUpdate's
deletions are applied before its entities, and deleting ALL clears only its own topic.
Message size is the scene's cost (JSON encoding is most of it): numbers are rounded to
DECIMALS, empty primitive lists are left out.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

FRAME = "enu"
SCHEMA_NAME = "foxglove.SceneUpdate"
DELETE_ID, DELETE_ALL = 0, 1  # SceneEntityDeletion.type
LINE_STRIP = 0  # LinePrimitive.type
DECIMALS = 4  # m, m/s: positions and sizes to 0.1 mm (short JSON numbers encode faster)

Color = tuple[float, float, float, float]
VEHICLE: Color = (0.1, 0.1, 0.1, 1.0)
FLOWN: Color = (0.12, 0.47, 0.71, 1.0)  # flown velocity (matplotlib tab:blue)
COMMAND: Color = (0.17, 0.63, 0.17, 1.0)  # commanded velocity (tab:green)
OBSTACLE: Color = (0.84, 0.15, 0.16, 0.85)  # obstacle at its radius (tab:red)
INFLATED: Color = (0.84, 0.15, 0.16, 0.18)  # the planner's inflated radius R~
OBSTACLE_VEL: Color = (0.55, 0.0, 0.0, 1.0)
CONE: Color = (1.0, 0.5, 0.05, 0.25)  # collision cone of a threatening obstacle (tab:orange)
GLOBAL: Color = (0.5, 0.5, 0.5, 1.0)
LOCAL: Color = (1.0, 0.5, 0.05, 1.0)


def stamp(seconds: float) -> dict[str, int]:
    """Seconds -> {"sec", "nsec"} (negative or non-finite -> 0)."""
    ns = int(round(seconds * 1e9)) if math.isfinite(seconds) and seconds > 0 else 0
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _xyz(p: Sequence[float]) -> dict[str, float]:
    return {"x": round(float(p[0]), DECIMALS), "y": round(float(p[1]), DECIMALS),
            "z": round(float(p[2]), DECIMALS)}


def _rgba(c: Color) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


_X, _Z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


def _turns(axis: np.ndarray, half_turn: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions x, y, z, w turning the unit `axis` onto each row of d (N, 3):
    (axis x u, 1 + axis . u) normalised; identity for d = 0, half a turn about `half_turn`
    (perpendicular to axis) for d opposite to it."""
    n = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = d / np.where(n > 1e-12, n, 1.0)[:, None]
    q = np.concatenate([np.cross(axis, u), (1.0 + u @ axis)[:, None]], axis=1)
    q[n <= 1e-12] = (0.0, 0.0, 0.0, 1.0)
    # Only an exact opposite leaves nothing to normalise: |q| = 2 cos(angle / 2); a
    # direction 1e-5 rad off the opposite still has |axis x u| = 1e-5 to turn about.
    size = np.sqrt(np.einsum("ij,ij->i", q, q))
    q[size < 1e-9] = (*half_turn, 0.0)
    return q / np.linalg.norm(q, axis=1)[:, None]


def _quat(q: np.ndarray) -> dict[str, float]:
    x, y, z, w = np.round(q, 6).tolist()
    return {"x": x, "y": y, "z": z, "w": w}


def quats_x_to(d: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions x, y, z, w turning +x onto each row of d (N, 3) (arrows)."""
    return _turns(_X, _Z, np.asarray(d, float))


def quat_x_to(d: np.ndarray) -> dict[str, float]:
    """Unit quaternion turning +x onto the direction d (3,) (identity for d = 0)."""
    return _quat(_turns(_X, _Z, np.asarray(d, float).reshape(1, 3))[0])


def quat_z_to(d: np.ndarray) -> dict[str, float]:
    """Unit quaternion turning +z onto the direction d (3,) (identity for d = 0)."""
    return _quat(_turns(_Z, _X, np.asarray(d, float).reshape(1, 3))[0])


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def spheres(centres: np.ndarray, radii: np.ndarray, color: Color) -> list[dict[str, Any]]:
    """SpherePrimitives, one per row of centres (N, 3) m with radii (N,) m."""
    rgba = _rgba(color)
    c = np.round(np.asarray(centres, float), DECIMALS).tolist()
    d = np.round(2.0 * np.maximum(np.asarray(radii, float), 0.0), DECIMALS).tolist()
    return [{"pose": {"position": {"x": x, "y": y, "z": z}, "orientation": _IDENTITY},
             "size": {"x": di, "y": di, "z": di}, "color": rgba}
            for (x, y, z), di in zip(c, d, strict=True)]


def arrows(starts: np.ndarray, vectors: np.ndarray, color: Color,
           diameter: float = 0.08) -> list[dict[str, Any] | None]:
    """ArrowPrimitives from each row of starts along each row of vectors (N, 3) m (head 30 %
    of the length, at most 4 shaft diameters; None where shorter than 1 cm)."""
    rgba = _rgba(color)
    v = np.asarray(vectors, float)
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    head = np.minimum(0.3 * length, 4.0 * diameter)
    q = np.round(quats_x_to(v), 6).tolist()
    s = np.round(np.asarray(starts, float), DECIMALS).tolist()
    shaft = np.round(length - head, DECIMALS).tolist()
    head_l = np.round(head, DECIMALS).tolist()
    out: list[dict[str, Any] | None] = []
    for (x, y, z), (qx, qy, qz, qw), sl, hl, ok in zip(s, q, shaft, head_l,
                                                       (length >= 0.01).tolist(), strict=True):
        out.append({"pose": {"position": {"x": x, "y": y, "z": z},
                             "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                    "shaft_length": sl, "shaft_diameter": diameter, "head_length": hl,
                    "head_diameter": 2.5 * diameter, "color": rgba} if ok else None)
    return out


def sphere(centre: Sequence[float], radius: float, color: Color) -> dict[str, Any]:
    """A SpherePrimitive at `centre` (3,) m of `radius` m."""
    return spheres(np.asarray(centre, float).reshape(1, 3), np.array([radius]), color)[0]


def arrow(start: Sequence[float], vector: np.ndarray, color: Color,
          diameter: float = 0.08) -> dict[str, Any] | None:
    """An arrow from `start` along `vector` (m), or None when it is shorter than 1 cm."""
    return arrows(np.asarray(start, float).reshape(1, 3),
                  np.asarray(vector, float).reshape(1, 3), color, diameter)[0]


def cone(apex: np.ndarray, axis: np.ndarray, half_angle: float, length: float,
         color: Color) -> dict[str, Any]:
    """A cone (CylinderPrimitive, top_scale 0) with its apex at `apex` (3,), opening along the
    unit `axis` (3,) with `half_angle` (rad), cut `length` m from the apex."""
    base = round(2.0 * length * math.tan(min(max(half_angle, 0.0), 1.5)), DECIMALS)
    centre = apex + axis * (0.5 * length)
    return {"pose": {"position": _xyz(centre), "orientation": quat_z_to(-axis)},
            "size": {"x": base, "y": base, "z": round(float(length), DECIMALS)}, "bottom_scale": 1.0,
            "top_scale": 0.0, "color": _rgba(color)}


def line_strip(points: np.ndarray, color: Color, thickness: float = 0.08) -> dict[str, Any]:
    return {"type": LINE_STRIP, "pose": {"position": _xyz((0, 0, 0)), "orientation": _IDENTITY},
            "thickness": thickness, "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": z}
                       for x, y, z in np.round(np.asarray(points, float), DECIMALS).tolist()],
            "color": _rgba(color), "colors": [], "indices": []}


def entity(time_s: float, entity_id: str, metadata: dict[str, Any] | None = None,
           **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A SceneEntity in FRAME; `primitives`: spheres=[...], arrows=[...], cylinders=[...]...
    (None items are dropped; a kind without items is left out of the message, which
    Foxglove reads as empty, as any field a JSON message omits)."""
    out: dict[str, Any] = {
        "timestamp": stamp(time_s), "frame_id": FRAME, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
        "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()]}
    for kind, got in primitives.items():  # empty kinds left out: Foxglove fills them in
        kept = [p for p in got if p is not None]
        if kept:
            out[kind] = kept
    return out


def update(time_s: float, entities: list[dict[str, Any]], clear: bool = False,
           delete: Sequence[str] = ()) -> dict[str, Any]:
    """A SceneUpdate: `clear` deletes every entity of the topic first, `delete` those ids."""
    dels = [{"timestamp": stamp(time_s), "type": DELETE_ALL, "id": ""}] if clear else []
    dels += [{"timestamp": stamp(time_s), "type": DELETE_ID, "id": i} for i in delete]
    return {"deletions": dels, "entities": entities}


# ---- the JSON schema of foxglove.SceneUpdate (the fields Foxglove's 3D panel reads) ----

_PRIMITIVES = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
               "models")


def _obj(title: str, **props: Any) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


_NUM = {"type": "number"}
_TIME = _obj("time", sec={"type": "integer", "minimum": 0},
             nsec={"type": "integer", "minimum": 0, "maximum": 999_999_999})
_V3 = _obj("foxglove.Vector3", x=_NUM, y=_NUM, z=_NUM)
_P3 = _obj("foxglove.Point3", x=_NUM, y=_NUM, z=_NUM)
_Q = _obj("foxglove.Quaternion", x=_NUM, y=_NUM, z=_NUM, w=_NUM)
_POSE = _obj("foxglove.Pose", position=_V3, orientation=_Q)
_COLOR = _obj("foxglove.Color", r=_NUM, g=_NUM, b=_NUM, a=_NUM)


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


_PRIMITIVE_SCHEMAS = {
    "arrows": _obj("foxglove.ArrowPrimitive", pose=_POSE, shaft_length=_NUM,
                   shaft_diameter=_NUM, head_length=_NUM, head_diameter=_NUM, color=_COLOR),
    "cubes": _obj("foxglove.CubePrimitive", pose=_POSE, size=_V3, color=_COLOR),
    "spheres": _obj("foxglove.SpherePrimitive", pose=_POSE, size=_V3, color=_COLOR),
    "cylinders": _obj("foxglove.CylinderPrimitive", pose=_POSE, size=_V3, bottom_scale=_NUM,
                      top_scale=_NUM, color=_COLOR),
    "lines": _obj("foxglove.LinePrimitive", type={"type": "integer", "enum": [0, 1, 2]},
                  pose=_POSE, thickness=_NUM, scale_invariant={"type": "boolean"},
                  points=_arr(_P3), color=_COLOR, colors=_arr(_COLOR),
                  indices=_arr({"type": "integer", "minimum": 0})),
    "triangles": _obj("foxglove.TriangleListPrimitive", pose=_POSE, points=_arr(_P3),
                      color=_COLOR, colors=_arr(_COLOR),
                      indices=_arr({"type": "integer", "minimum": 0})),
    "texts": _obj("foxglove.TextPrimitive", pose=_POSE, billboard={"type": "boolean"},
                  font_size=_NUM, scale_invariant={"type": "boolean"}, color=_COLOR,
                  text={"type": "string"}),
    "models": _obj("foxglove.ModelPrimitive", pose=_POSE, scale=_V3, color=_COLOR,
                   override_color={"type": "boolean"}, url={"type": "string"},
                   media_type={"type": "string"},
                   data={"type": "string", "contentEncoding": "base64"}),
}
_ENTITY = _obj("foxglove.SceneEntity", timestamp=_TIME, frame_id={"type": "string"},
               id={"type": "string"}, lifetime=_TIME, frame_locked={"type": "boolean"},
               metadata=_arr(_obj("foxglove.KeyValuePair", key={"type": "string"},
                                  value={"type": "string"})),
               **{k: _arr(v) for k, v in _PRIMITIVE_SCHEMAS.items()})
_DELETION = _obj("foxglove.SceneEntityDeletion", timestamp=_TIME,
                 type={"type": "integer", "enum": [DELETE_ID, DELETE_ALL]},
                 id={"type": "string"})
SCENE_UPDATE_SCHEMA: bytes = json.dumps({
    **_obj(SCHEMA_NAME, deletions=_arr(_DELETION), entities=_arr(_ENTITY)),
    "description": "An update to the entities displayed in a 3D scene"}).encode()
