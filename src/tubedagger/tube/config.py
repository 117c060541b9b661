"""The settings of a tube computation, importable without jax (the CLI builds its options from them).

`GoTubeConfig` validates every value when built (a ValueError naming the
field, its value and what is allowed); `tube.gotube.compute_tube` runs it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import TYPE_CHECKING, Annotated, Literal, Optional

import tyro

if TYPE_CHECKING:
    from tubedagger.tube.systems import ClosedLoop

INITIAL_SETS = ("sphere", "ball", "reset")
"""Initial-set kinds: the sphere |x0 - c0| = r0 (GoTube), the ball |x0 - c0| <= r0
(uniform in its volume), or the system's reset distribution."""
START_WORDS = {"sphere": "the sphere |x0 - c0| = r0", "ball": "the ball |x0 - c0| <= r0",
               "reset": "the reset distribution", "recorded": "the recorded start distribution"}
"""Where a tube's trajectories start, in words, by the `initial_set` its file records ("recorded": a
`tube.recorded` tube); every claim and certificate says it with these words (`start_words`)."""
METRICS = ("pca", "ball", "sensitivity")
CENTERS = ("nominal", "mean")
BOUNDS = ("order", "lipschitz")
STATEMENTS = ("joint", "per-step")
QUANTILES = ("claim", "max")
"""Which counted score sets the radius: the order statistic the claim needs ("claim"), or the largest ("max")."""
MU_CLAIM, MU_PAPER = 1.0, 1.1
"""μ when none is given: 1.0 under the quantile "claim" (the radius is the order statistic the claim needs,
not more; the paper's appendix table), 1.1 under "max" and GoTube's Lipschitz caps (the paper's text)."""
JOINT_SCALES = ("calibrated", "probe")
"""Where a joint tube's per-slice scale s_t comes from: a calibration batch's (1 - gamma)-quantile per slice
("calibrated"), or the probe batch's largest distance ("probe", the scale before calibration existed)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class GoTubeConfig:
    """Settings of a tube computation (the paper's gamma 0.2, r0 0.1, batch 512; mu 1.0 for the claim's radius).

    Defaults give a whole-trajectory ("joint") tube under the
    distribution-free order bound, from the system's reset distribution
    where it has one (env closed loops) and from the sphere otherwise (ODEs).
    """

    gamma: float = 0.2
    """Allowed probability of a fresh trajectory outside the tube (joint) or a slice (per-step), in (0, 1)."""
    mu: Annotated[Optional[float], tyro.conf.arg(metavar="FLOAT")] = None
    """Tightness factor: radius = mu * the counted order statistic (`quantile`); >= 1, > 1 for the Lipschitz
    bound. None: 1.0 under the quantile "claim" (the radius the claim needs, not more; the paper's appendix
    table), 1.1 under "max" and the Lipschitz bound (the paper's text, GoTube's). `mu_used` is the value."""
    radius: float = 0.1
    """r0, the radius of the sphere/ball of initial states (unused for initial_set "reset")."""
    initial_set: Annotated[Optional[Literal["sphere", "ball", "reset"]],
                           tyro.conf.arg(metavar="{sphere,ball,reset}")] = None
    """Where initial states are drawn: "sphere" (|x0 - c0| = r0, GoTube's), "ball"
    (uniform in |x0 - c0| <= r0) or "reset" (the env's reset distribution);
    None: "reset" for systems that have one (envs), "sphere" otherwise (ODEs)."""
    statement: Literal["joint", "per-step"] = "joint"
    """"joint" (a fresh trajectory inside every slice at once) or "per-step" (each slice on its own)."""
    bound: Literal["order", "lipschitz"] = "order"
    """"order" (distribution-free order statistics) or "lipschitz" (GoTube's caps,
    heuristic, only for sphere starts of ODE systems)."""
    delta: float = 1e-3
    """Bound "order": the claim's confidence is >= 1 - delta; stop once N samples allow it ((1 - gamma)^N <=
    delta), in (0, 1)."""
    quantile: Annotated[Optional[Literal["claim", "max"]], tyro.conf.arg(metavar="{claim,max}")] = None
    """Which counted score sets the radius (`tube.order`): "claim" (the k-th smallest, k the smallest index
    with P(Binomial(N, 1 - gamma) >= k) <= delta: the 438th of 512 at gamma 0.2, delta 1e-3) or "max" (the
    largest, which covers ~1 - 1/N where the claim asks 1 - gamma). None: "claim" for bound "order", "max"
    for bound "lipschitz" (GoTube's caps are defined on the largest distance)."""
    joint_scale: Literal["calibrated", "probe"] = "calibrated"
    """Joint statement: the per-slice scale s_t of the scores max_t d_t / s_t. "calibrated": the (1 -
    gamma)-quantile per slice of a calibration batch drawn apart from the probe and the counted batches, so
    one joint order statistic widens each slice in proportion to its own spread; "probe": the probe's
    largest distance (the PCA metric is fitted to the probe, so its spread is small and uneven)."""
    batch_size: int = 512
    """Samples per batch (the fixed vmapped shape)."""
    max_samples: int = 16384
    """Give up (with a CoverageWarning) after this many counted samples."""
    metric: Literal["pca", "ball", "sensitivity"] = "pca"
    """"pca" (principal axes of the probe batch, scaled to hold it), "ball"
    (identity), or "sensitivity" (the centre's linearised image of the r0-ball)."""
    center: Literal["nominal", "mean"] = "nominal"
    """"nominal" (the trajectory from c0) or "mean" (the probe batch's mean)."""
    metric_floor: float = 2e-3
    """Smallest axis of a PCA or sensitivity ellipsoid, relative to its largest.
    Degenerate directions (constant observation dims, more outputs than
    initial dims) get this width instead of zero, so metrics stay positive
    definite with condition number <= 1 / metric_floor^2 = 2.5e5."""
    jacobian_chunk: int = 64
    """Bound "lipschitz": samples per vmapped Jacobian evaluation (bounds the
    memory of chunk * T * m * n floats); unused for a `ClosedLoop.sequential`
    system (ODEs on a CPU), which evaluates one start at a time."""

    def __post_init__(self):
        checks = [
            ("gamma", _number(self.gamma) and 0.0 < self.gamma < 1.0, "a number in (0, 1)"),
            # mu = 1 (the paper's appendix table) is the plain largest distance, which the order
            # bound covers; GoTube's Lipschitz caps need mu > 1 for a cap of positive radius.
            ("mu", self.mu is None or _number(self.mu) and (self.mu > 1.0 if self.bound == "lipschitz"
                                                            else self.mu >= 1.0),
             "None, or a number > 1 for bound 'lipschitz', >= 1 otherwise"),
            ("radius", _number(self.radius) and 0.0 < self.radius < math.inf, "a finite number > 0"),
            ("initial_set", self.initial_set is None or self.initial_set in INITIAL_SETS,
             f"None or one of {INITIAL_SETS}"),
            ("statement", self.statement in STATEMENTS, f"one of {STATEMENTS}"),
            ("bound", self.bound in BOUNDS, f"one of {BOUNDS}"),
            ("delta", _number(self.delta) and 0.0 < self.delta < 1.0, "a number in (0, 1)"),
            ("quantile", self.quantile is None or self.quantile in QUANTILES
             and not (self.quantile == "claim" and self.bound == "lipschitz"),
             f"None or one of {QUANTILES} ('claim' only for bound 'order': GoTube's Lipschitz caps are "
             "defined on the largest distance)"),
            ("joint_scale", self.joint_scale in JOINT_SCALES, f"one of {JOINT_SCALES}"),
            ("batch_size", _integer(self.batch_size) and self.batch_size >= 2 and self.batch_size % 2 == 0,
             "an even integer >= 2"),
            # batch_size compared only once it is an integer: its own check above names a bad one.
            ("max_samples", _integer(self.max_samples) and (not _integer(self.batch_size)
                                                            or self.max_samples >= self.batch_size),
             f"an integer >= batch_size ({self.batch_size})"),
            ("metric", self.metric in METRICS, f"one of {METRICS}"),
            ("center", self.center in CENTERS, f"one of {CENTERS}"),
            ("metric_floor", _number(self.metric_floor) and 0.0 < self.metric_floor <= 1.0, "a number in (0, 1]"),
            ("jacobian_chunk", _integer(self.jacobian_chunk) and self.jacobian_chunk >= 1, "an integer >= 1"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}; it must be {allowed}")

    @property
    def capacity(self) -> int:
        """max_samples rounded up to whole batches: the most counted samples a computation uses."""
        return -(-self.max_samples // self.batch_size) * self.batch_size

    @property
    def target(self) -> float:
        """What the bound must reach: 1 - gamma (Lipschitz coverage) or 1 - delta (order confidence)."""
        return 1.0 - self.gamma if self.bound == "lipschitz" else 1.0 - self.delta

    @property
    def quantile_rule(self) -> str:
        """The quantile rule used: `quantile`, or its default for the bound ("claim" / "max")."""
        return self.quantile or ("max" if self.bound == "lipschitz" else "claim")

    @property
    def mu_used(self) -> float:
        """The μ used: `mu`, or its default for the quantile rule (`MU_CLAIM` / `MU_PAPER`)."""
        return default_mu(self.quantile_rule) if self.mu is None else float(self.mu)

    @property
    def order_samples(self) -> int:
        """The fewest samples N with (1 - gamma)^N <= delta: what the order bound needs."""
        return math.ceil(math.log(self.delta) / math.log1p(-self.gamma))

    def initial_set_for(self, system: ClosedLoop) -> str:
        """The initial-set kind used for `system`; ValueError when it cannot start from it,
        or when the bound's assumptions do not hold for it."""
        kind = self.initial_set or system.default_initial_set
        if kind not in system.initial_sets:
            raise ValueError(f"initial_set = {kind!r}: system {system.name!r} has no reset distribution; "
                             f"allowed for it: {', '.join(system.initial_sets)}")
        if self.bound == "lipschitz":
            if not system.flow:
                raise ValueError(
                    f"bound = 'lipschitz' needs a flow (an ODE system): system {system.name!r} is a discrete "
                    "closed loop (episodes terminate and hold, contact), so the images of the sphere need not "
                    "bound the images of the ball; use bound = 'order'")
            if kind != "sphere":
                raise ValueError(f"bound = 'lipschitz' covers the sphere of initial states with caps; "
                                 f"initial_set = {kind!r} is not a sphere; use initial_set = 'sphere' or "
                                 "bound = 'order'")
        return kind


def start_words(kind) -> str:
    """`START_WORDS[kind]`, or "the initial set 'kind'" for a kind this version does not know."""
    return START_WORDS.get(kind, f"the initial set {kind!r}")


def _number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _integer(value) -> bool:
    # A float (64.0) or a bool is refused: a batch of 64.0 samples is a typo, not a size.
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def default_mu(quantile_rule: str) -> float:
    """μ when none is given (`MU_CLAIM` for "claim", `MU_PAPER` for "max")."""
    return MU_CLAIM if quantile_rule == "claim" else MU_PAPER
