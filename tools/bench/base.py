"""What a benchmark declares: its figures, their targets and how to measure them."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Benchmark:
    """A named set of speed figures: what each figure is, the targets, and how to measure them."""

    name: str
    summary: str
    figures: Mapping[str, str]
    """figure name -> what it measures and its unit."""
    targets: Mapping[str, float]
    """figure name -> upper bound the figure should stay under (same unit)."""
    run: Callable[[bool], dict[str, float]]
    """``run(quick)``: the figures; ``quick`` is a smoke run with few repeats."""

    def __post_init__(self) -> None:
        unknown = set(self.targets) - set(self.figures)
        if unknown:
            raise ValueError(f"benchmark {self.name}: targets for undeclared figures {sorted(unknown)}")

    def measure(self, quick: bool = False) -> dict[str, float]:
        """Run and check that exactly the declared figures came back, as finite-or-NaN floats."""
        fig = self.run(quick)
        missing, extra = set(self.figures) - set(fig), set(fig) - set(self.figures)
        if missing or extra:
            raise RuntimeError(f"benchmark {self.name}: missing figures {sorted(missing)}, "
                               f"undeclared {sorted(extra)}")
        return {k: float(fig[k]) for k in self.figures}
