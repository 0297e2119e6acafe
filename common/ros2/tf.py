"""A TF buffer: the transform tree of /tf and /tf_static, looked up at a stamp through a chain of frames.

Conventions (tf2's, in this project's notation): an edge ``parent -> child`` carries ``T_parent_child``,
the pose of ``child`` in ``parent``, which maps points expressed in ``child`` into ``parent``:
``p_parent = T_parent_child @ [p_child, 1]``. A frame has at most one parent. Quaternions are
``(x, y, z, w)`` as in geometry_msgs; translations are metres; stamps are integer nanoseconds.

Static edges hold for every stamp. A dynamic edge keeps a history of ``history_s`` seconds behind its
newest sample; between two samples the translation is interpolated linearly and the rotation by slerp;
a stamp up to ``tolerance_s`` before the oldest or after the newest sample uses that end sample (no
extrapolation); further out the lookup raises :class:`common.errors.TransformError`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.errors import TransformError

F64 = NDArray[np.float64]
#: Longest parent chain followed before the tree is declared cyclic.
MAX_DEPTH = 64


class TransformStamped(NamedTuple):
    """One geometry_msgs/TransformStamped: ``T_parent_child`` at ``stamp_ns``.

    ``translation`` (3,) [m] and ``quaternion`` (4,) ``(x, y, z, w)``, both float64, child in parent.
    """

    parent: str
    child: str
    stamp_ns: int
    translation: F64
    quaternion: F64


def quaternion_matrix(q_xyzw: F64 | tuple[float, float, float, float]) -> F64:
    """(3, 3) rotation matrix of a quaternion ``(x, y, z, w)``, normalised first.

    :raises ValueError: for a zero or non-finite quaternion.
    """
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and n > 0):
        raise ValueError(f"quaternion {(x, y, z, w)} is zero or not finite")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quaternion(R: F64) -> F64:
    """``(x, y, z, w)`` of a rotation matrix, the inverse of :func:`quaternion_matrix` (Shepperd's method:
    the largest of the four as the pivot)."""
    tr = float(np.trace(R))
    i = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    return np.asarray(q, np.float64)


def transform_matrix(translation: F64, q_xyzw: F64) -> F64:
    """(4, 4) float64 rigid transform from a translation [m] and a quaternion ``(x, y, z, w)``."""
    T = np.eye(4)
    T[:3, :3] = quaternion_matrix(q_xyzw)
    T[:3, 3] = np.asarray(translation, np.float64)
    return T


def invert(T: F64) -> F64:
    """Inverse of a (4, 4) rigid transform: ``[R^T, -R^T t]``."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def slerp(q0: F64, q1: F64, alpha: float) -> F64:
    """Spherical linear interpolation of unit quaternions ``(x, y, z, w)`` along the shorter arc.

    ``alpha`` in [0, 1]: 0 gives ``q0``, 1 gives ``q1`` (up to sign).
    """
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:  # q and -q are one rotation: take the short way
        q1, d = -q1, -d
    if d > 0.9995:  # nearly parallel: lerp is exact to rounding and avoids dividing by sin(~0)
        q = q0 + alpha * (q1 - q0)
        return np.asarray(q / np.linalg.norm(q), np.float64)
    theta = math.acos(min(d, 1.0))
    s = math.sin(theta)
    return np.asarray((math.sin((1 - alpha) * theta) * q0 + math.sin(alpha * theta) * q1) / s, np.float64)


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    translations: list[F64] = field(default_factory=list)
    quaternions: list[F64] = field(default_factory=list)


class TfBuffer:
    """The transform tree, fed with :class:`TransformStamped` and queried with :meth:`lookup`.

    :param history_s: seconds of dynamic samples kept per edge behind its newest one.
    :param tolerance_s: how far before the oldest or after the newest sample of a dynamic edge a
        lookup may ask and get that end sample [s].
    """

    def __init__(self, history_s: float = 10.0, tolerance_s: float = 0.1) -> None:
        if not (math.isfinite(history_s) and history_s > 0):
            raise ValueError(f"history_s must be finite and > 0, got {history_s}")
        if not (math.isfinite(tolerance_s) and tolerance_s >= 0):
            raise ValueError(f"tolerance_s must be finite and >= 0, got {tolerance_s}")
        self.history_ns = int(history_s * 1e9)
        self.tolerance_ns = int(tolerance_s * 1e9)
        self._edges: dict[str, _Edge] = {}

    def frames(self) -> set[str]:
        """Every frame named by an edge, parents and children."""
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def add(self, transforms: Iterable[TransformStamped], static: bool = False) -> None:
        """Insert transforms (from /tf, or /tf_static with ``static=True``).

        A static transform replaces its child's edge; a dynamic sample joins the history of its
        child's dynamic edge (any order of stamps), which restarts when the parent changes or the
        edge was static. Samples older than ``history_s`` behind the newest are dropped.

        :raises ValueError: on an empty or equal parent/child name or a non-finite transform.
        """
        for tf in transforms:
            self._add_one(tf, static)

    def _add_one(self, tf: TransformStamped, static: bool) -> None:
        t = np.asarray(tf.translation, np.float64).reshape(3)
        q = np.asarray(tf.quaternion, np.float64).reshape(4)
        if not tf.parent or not tf.child or tf.parent == tf.child:
            raise ValueError(f"transform {tf.parent!r} -> {tf.child!r} needs two different frame names")
        if not (np.isfinite(t).all() and np.isfinite(q).all() and np.linalg.norm(q) > 0):
            raise ValueError(f"transform {tf.parent!r} -> {tf.child!r} is not finite or has a zero quaternion")
        q = q / np.linalg.norm(q)
        edge = self._edges.get(tf.child)
        if static or edge is None or edge.static or edge.parent != tf.parent:
            edge = self._edges[tf.child] = _Edge(tf.parent, static)
        if static:
            edge.stamps, edge.translations, edge.quaternions = [int(tf.stamp_ns)], [t], [q]
            return
        i = bisect.bisect_left(edge.stamps, int(tf.stamp_ns))
        if i < len(edge.stamps) and edge.stamps[i] == tf.stamp_ns:  # a re-sent sample replaces its twin
            edge.translations[i], edge.quaternions[i] = t, q
        else:
            edge.stamps.insert(i, int(tf.stamp_ns))
            edge.translations.insert(i, t)
            edge.quaternions.insert(i, q)
        cut = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.history_ns)
        if cut:
            del edge.stamps[:cut], edge.translations[:cut], edge.quaternions[:cut]

    def _edge_at(self, child: str, stamp_ns: int, tolerance_ns: int) -> F64:
        """``T_parent_child`` (4, 4) of ``child``'s edge at ``stamp_ns``."""
        e = self._edges[child]
        if e.static:
            return transform_matrix(e.translations[0], e.quaternions[0])
        s = e.stamps
        if stamp_ns < s[0] - tolerance_ns or stamp_ns > s[-1] + tolerance_ns:
            raise TransformError(f"{e.parent} -> {child}", f"stamp {stamp_ns} ns is outside the history "
                                 f"[{s[0]}, {s[-1]}] ns (tolerance {tolerance_ns} ns)", "extrapolation")
        if stamp_ns <= s[0]:
            return transform_matrix(e.translations[0], e.quaternions[0])
        if stamp_ns >= s[-1]:
            return transform_matrix(e.translations[-1], e.quaternions[-1])
        i = bisect.bisect_right(s, stamp_ns)  # s[i - 1] <= stamp < s[i]
        alpha = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        t = (1 - alpha) * e.translations[i - 1] + alpha * e.translations[i]
        return transform_matrix(t, slerp(e.quaternions[i - 1], e.quaternions[i], alpha))

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root, nearest first."""
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
            if len(chain) > MAX_DEPTH:
                raise TransformError(frame, f"parent chain longer than {MAX_DEPTH} frames (a cycle?)", "cycle")
        return chain

    def _to_ancestor(self, chain: list[str], ancestor: str, stamp_ns: int, tolerance_ns: int) -> F64:
        """``T_ancestor_frame`` for ``frame = chain[0]``, composing the edges up to ``ancestor``."""
        T = np.eye(4)
        for child in chain[:chain.index(ancestor)]:
            T = self._edge_at(child, stamp_ns, tolerance_ns) @ T
        return T

    def lookup(self, parent: str, child: str, stamp_ns: int, strict: bool = False) -> F64:
        """``T_parent_child`` (4, 4) float64 at ``stamp_ns`` [ns]: maps points in ``child`` into ``parent``.

        The frames may be any two frames of one tree (e.g. ``odom`` and ``velodyne`` through
        ``base_link``); each dynamic edge on the path is interpolated at ``stamp_ns``. With ``strict``
        every dynamic edge must have samples on both sides of the stamp (no tolerance).

        :raises TransformError: kind ``unknown_frame`` for a frame no edge names, ``disconnected`` for
            frames in different trees, ``extrapolation`` for a stamp outside an edge's history.
        """
        known = self.frames()
        for f in (parent, child):
            if f not in known:
                raise TransformError(f, f"unknown frame; known: {sorted(known)}", "unknown_frame")
        up_child, up_parent = self._chain(child), self._chain(parent)
        common = next((f for f in up_child if f in set(up_parent)), None)
        if common is None:
            raise TransformError(f"{parent} <- {child}", f"no common ancestor (roots {up_parent[-1]!r} and "
                                 f"{up_child[-1]!r})", "disconnected")
        tol = 0 if strict else self.tolerance_ns
        T_common_child = self._to_ancestor(up_child, common, int(stamp_ns), tol)
        T_common_parent = self._to_ancestor(up_parent, common, int(stamp_ns), tol)
        return invert(T_common_parent) @ T_common_child

    def lookup_rt(self, parent: str, child: str, stamp_ns: int) -> tuple[F64, F64]:
        """:meth:`lookup` as ``(R, t)``: rotation (3, 3) and translation (3,) [m] of ``child`` in ``parent``."""
        T = self.lookup(parent, child, stamp_ns)
        return T[:3, :3].copy(), T[:3, 3].copy()
