"""The building blocks of the config models (``common.config``): the error every invalid
setting raises, the enumerations of the settings that take names, and the strict base model.
Import them from ``common.config``, where the models are."""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict


class ConfigError(ValueError):
    """An invalid configuration; the message names the field and the value."""


class RewardMode(StrEnum):
    """How a step is rewarded (DESIGN.md §2)."""

    PATH = "path"  # eq. 12: discounted line integral of ρ plus the region impulse
    POINTWISE = "pointwise"  # ρ(s') + region reward at s' (variants without SCMDP)


class DiscountMode(StrEnum):
    """How a step is discounted."""

    STEP = "step"  # eq. 15: γ_k = γ0^(L/κ) with the travelled length L
    FIXED = "fixed"  # a constant γ


class StepMode(StrEnum):
    """Whether the actor chooses the step length."""

    VARIABLE = "variable"  # Δs from the first actor output, mapped to [Δs_min, Δs_max]
    FIXED = "fixed"  # Δs = fixed_step; the first actor output is ignored


class CriticInput(StrEnum):
    """What the critic sees of an action."""

    ACTION = "action"  # the actor's output a
    DISPLACEMENT = "displacement"  # [a_0, ℓ·u]: all directions of a vanishing step look alike


class Precision(StrEnum):
    """Arithmetic of the networks' hidden products (``common.learning.precision``)."""

    AUTO = "auto"  # bf16 where it pays on a CPU that multiplies bf16 natively, else fp32
    FP32 = "fp32"
    BF16 = "bf16"


class Reading(StrEnum):
    """Which reading of Algorithm 1 a run follows (DESIGN.md §5)."""

    AS_WRITTEN = "as_written"  # literally: bootstrapped targets, plain DDPG actor, B_j = B ∪ own
    GUIDED = "guided"  # with the project's documented additions (guidance, actor terms)


class CommonKind(StrEnum):
    """What the common stage learns from (DESIGN.md §5)."""

    RRG = "rrg"  # the RVSDRL framework: the graph's edges as transitions
    ONLINE = "online"  # the swarm's own episodes, flown by the shared agent


class StepDist(StrEnum):
    """How the RRG draws its random step length Δs_rand."""

    UNIFORM = "uniform"
    LOGUNIFORM = "loguniform"


class OwnTargets(StrEnum):
    """Critic targets of a UAV's own transitions."""

    BOOTSTRAP = "bootstrap"  # the paper: r + γ·Q'(s', μ'(s'))
    GRAPH = "graph"  # r + γ·V_G(s'), the graph lookahead (beyond the paper)


class StrictModel(BaseModel):
    """Base for config models: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, use_enum_values=False)
