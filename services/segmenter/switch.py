"""The density switch: which tier's models segment the next frame, from the density of the last output.

Pure logic, no I/O and no clock of its own (the caller passes the time), so it is tested on scripted
sequences. Tiers, from fast to accurate: ``sparse`` (density < ``sparse_below``), ``moderate``,
``dense`` (density > ``dense_above``).

Hysteresis ``h``: leaving the current tier needs the density ``h`` beyond the boundary (up: above
``boundary + h``; down: below ``boundary - h``), so noise around a threshold does not flip the tier.
Minimum dwell: after a change, the tier is held for ``min_dwell_s`` whatever the density does. The
very first change is not held back (there is nothing to dwell on yet). A jump over the middle tier
(sparse <-> dense) happens in one step when the density is past both boundaries.
"""

from __future__ import annotations

from typing import Final

from common.settings import SegmenterTunables
from services.segmenter.settings import TIERS, Tier

_RANK: Final = {t: i for i, t in enumerate(TIERS)}


def target_tier(d: float, current: Tier, t: SegmenterTunables) -> Tier:
    """The tier density ``d`` calls for, seen from ``current`` (hysteresis applied, no dwell)."""
    h = t.hysteresis
    if _RANK[current] == 0:  # sparse: move up only when clearly past a boundary
        return "dense" if d > t.dense_above + h else "moderate" if d >= t.sparse_below + h else "sparse"
    if _RANK[current] == 2:  # dense: move down only when clearly below a boundary
        return "sparse" if d < t.sparse_below - h else "moderate" if d < t.dense_above - h else "dense"
    if d > t.dense_above + h:
        return "dense"
    return "sparse" if d < t.sparse_below - h else "moderate"


class DensitySwitch:
    """Tier state of one camera stream; ``tunables`` may be replaced at any time (read at each update)."""

    def __init__(self, tunables: SegmenterTunables, tier: Tier = "sparse") -> None:
        self.tunables = tunables
        self.tier: Tier = tier
        self.switches = 0
        self._since_s: float | None = None

    def update(self, d: float, now_s: float) -> Tier:
        """Feed the density of the latest output at time ``now_s`` [s]; returns the tier for the next frame."""
        want = target_tier(d, self.tier, self.tunables)
        if want != self.tier and self._dwelt(now_s):
            self.tier, self._since_s = want, now_s
            self.switches += 1
        return self.tier

    def _dwelt(self, now_s: float) -> bool:
        return self._since_s is None or now_s - self._since_s >= self.tunables.min_dwell_s
