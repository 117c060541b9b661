"""The options of `host-run --expert browser` (no jax: `--help` stays quick)."""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

BROWSER = "browser"
"""The expert name that makes `host-run` serve the teleop page and take the person's input."""


@dataclasses.dataclass(frozen=True)
class TeleopConfig:
    """A person at the teleop page as the expert (`--expert browser`); ignored for other experts."""

    teleop_host: str = "127.0.0.1"
    """Address the page is served on (127.0.0.1: this machine only; the URL's token admits the page)."""
    teleop_port: int = 0
    """Port of the page (0: a free port, printed with the URL)."""
    teleop_rate: float = 20.0
    """Control rate in Hz, held in wall time at every step of the demonstrations and collection episodes
    (evaluation episodes run at full speed)."""
    teleop_absent: float = 3.0
    """Seconds without a message from the page, while the person is needed, after which the run pauses
    (a closed tab); it resumes when the page is open again."""
    teleop_simulate: Optional[str] = None
    """A simulated person instead of a real one, 'module:callable' of its policy obs -> action in env units
    (e.g. tubedagger.host.toy:point_mass_expert); the page still shows the run."""
    teleop_delay: float = 0.25
    """The simulated person's reaction delay in seconds."""
    teleop_noise: float = 0.1
    """The simulated person's action noise (std, in [-1, 1] action units)."""
    teleop_latency: float = 0.3
    """The simulated person's take-over latency in seconds (from 'you are needed' to hands on)."""
    teleop_open: bool = False
    """Open the page in this machine's web browser."""

    def __post_init__(self):
        checks = {"teleop_rate": (self.teleop_rate, 0.0, 1000.0), "teleop_absent": (self.teleop_absent, 0.0, None),
                  "teleop_delay": (self.teleop_delay, None, None), "teleop_noise": (self.teleop_noise, None, None),
                  "teleop_latency": (self.teleop_latency, None, None)}
        for name, (value, above, at_most) in checks.items():
            low = 0.0 if above is None else above
            ok = isinstance(value, (int, float)) and math.isfinite(value) and (value >= low if above is None
                                                                               else value > low)
            if at_most is not None:
                ok = ok and value <= at_most
            if not ok:
                bound = f"> {low:g}" if above is not None else f">= {low:g}"
                bound += f" and <= {at_most:g}" if at_most is not None else ""
                raise ValueError(f"--{name.replace('_', '-')} {value!r}; allowed: a finite number {bound}")
        if not (isinstance(self.teleop_port, int) and 0 <= self.teleop_port <= 65535):
            raise ValueError(f"--teleop-port {self.teleop_port!r}; allowed: an int in [0, 65535] (0: a free port)")
