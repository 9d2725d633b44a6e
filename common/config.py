"""Validated configuration models, loadable from JSON/TOML files and overridable by ``key=value``.

``EnvConfig`` holds every constant of DESIGN.md §2 (the SCMDP task). Defaults reproduce the
paper's setting where the paper gives one (step range (0.01, 2)); the others are documented
choices of this project.
"""

from __future__ import annotations

import copy
import re
from typing import Any

from pydantic import Field, field_validator, model_validator

from common.config_base import (
    CommonKind,
    CriticInput,
    DiscountMode,
    OwnTargets,
    Precision,
    Reading,
    RewardMode,
    StepDist,
    StepMode,
    StrictModel,
)
from common.config_base import (
    ConfigError as ConfigError,  # re-exported: every caller raises or catches it from here
)
from common.config_migrations import migrate_config, swarm_of_common
from common.presets import READINGS, VARIANTS, preset
from common.types import ActorTerms


class EnvConfig(StrictModel):
    """Constants of the SCMDP task (DESIGN.md §2)."""

    step_min: float = Field(
        0.01, gt=0, description="Δs_min > 0 (Theorem 2). Paper: 0.01; guided: presets.READINGS."
    )
    step_max: float = Field(2.0, gt=0, description="Δs_max ≥ Δs_min. Paper: 2.")
    gamma0: float = Field(0.99, gt=0, lt=1, description="Baseline discount γ0 ∈ (0, 1) of eq. 15.")
    kappa: float = Field(
        0.1, gt=0, description="Length scale κ of eq. 15: γ per unit length is γ0^(1/κ) ≈ 0.904."
    )
    c_rho: float = Field(1.0, ge=0, description="C_ρ of the density ρ(s) = −C_ρ‖s − g‖/D_ref.")
    c_goal: float = Field(100.0, ge=0, description="C_goal: impulse on entering the goal.")
    c_obs: float = Field(
        100.0, ge=0, description="C_obs: penalty on entering an obstacle / leaving."
    )
    d_ref: float | None = Field(
        None, gt=0, description="D_ref normaliser of ρ; None = the arena diagonal."
    )
    gamma_fixed: float = Field(0.99, gt=0, lt=1, description="γ of the fixed-discount variants.")
    max_steps: int = Field(100, ge=1, description="Episode truncation (no terminal): the fewest.")
    route_step: float | None = Field(
        0.2, gt=0, description="The budget follows the map: ⌈L / route_step⌉ steps where that"
        " exceeds max_steps, L the map's longest route to the goal (common/sim/routes.py), so"
        " that long routes fit at steps of route_step; None: max_steps alone. Guided: presets.",
    )  # fmt: skip
    timeout_terminal: bool = Field(
        False,
        description="Off the DESIGN reading: store the step that reaches max_steps as terminal"
        " (no bootstrap), so that the return sees the step budget (diagnostic option).",
    )
    step_cost: float = Field(
        0.0,
        ge=0,
        description="Outside the SCMDP (issue 27's additions): a cost subtracted from every"
        " step's reward, so that the same path cut into more steps earns less. Paper: none (0).",
    )
    reward_mode: RewardMode = Field(RewardMode.PATH, description="path (eq. 12) or pointwise.")
    discount_mode: DiscountMode = Field(DiscountMode.STEP, description="step (eq. 15) or fixed.")
    step_mode: StepMode = Field(StepMode.VARIABLE, description="variable or fixed step length.")
    fixed_step: float = Field(0.6, gt=0, description="Δs of the fixed-step mode.")

    @model_validator(mode="after")
    def _check(self) -> EnvConfig:
        if self.step_max < self.step_min:
            raise ValueError(
                f"step_max = {self.step_max} is below step_min = {self.step_min}: "
                "need step_min ≤ step_max"
            )
        return self


_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def check_device_name(device: str) -> str:
    """``cpu``, ``cuda`` or ``cuda:N`` (whether this machine has it is checked where a run starts)."""
    if not _DEVICE.match(device):
        raise ValueError("use cpu or cuda[:N]")
    return device


class AgentConfig(StrictModel):
    """DDPG (and its TD3 options) for an ensemble of K independent agents."""

    hidden: list[int] = Field(
        [64, 64], min_length=1, description="Hidden layer sizes of both nets."
    )
    actor_lr: float = Field(1e-3, gt=0, description="Adam learning rate of the actor.")
    critic_lr: float = Field(1e-3, gt=0, description="Adam learning rate of the critic.")
    tau: float = Field(0.005, gt=0, le=1, description="Polyak factor of the target networks.")
    batch_size: int = Field(256, ge=1, description="Transitions per update per agent (n_B).")
    noise_std: float = Field(0.2, ge=0, description="Gaussian exploration noise (actor space).")
    twin_critic: bool = Field(False, description="TD3: min of two critics in the target.")
    target_noise: float = Field(0.0, ge=0, description="TD3 target policy smoothing std (0 = off).")
    target_noise_clip: float = Field(0.5, ge=0, description="Clip of the target smoothing noise.")
    actor_delay: int = Field(1, ge=1, description="Critic updates per actor update (TD3: 2).")
    bc_weight: float = Field(0.0, ge=0, description="TD3+BC behaviour term weight (0: DDPG).")
    target_max: float | None = Field(
        None, description="Clip Q' in the critic target at this (no return exceeds c_goal)."
    )
    noise_std_length: float | None = Field(
        None, ge=0, description="Exploration noise of the step-length output; None = noise_std."
    )
    critic_input: CriticInput = Field(
        CriticInput.ACTION,
        description="What the critic sees of an action: 'action' = the actor's output a;"
        " 'displacement' (variable steps only) = [a_0, ℓ·u], the step's length share times its"
        " unit direction, so that all directions of a vanishing step look alike to the critic.",
    )  # fmt: skip
    fourier_octaves: int = Field(
        5, ge=0, le=12,
        description="Beyond the paper: the networks also see sin and cos of each position"
        " coordinate times π·2^j, j < this (positional encoding, Tancik et al. 2020: an MLP of raw"
        " coordinates learns fine detail slowly); 0 = the raw position only (the paper's).",
    )  # fmt: skip
    device: str = Field("cpu", description="torch device: cpu or cuda[:N].")
    precision: Precision = Field(
        Precision.AUTO,
        description="The hidden layers' products: 'fp32'; 'bf16' (oneDNN multiplies them with"
        " bf16 operands and fp32 sums on CPUs with AMX/AVX512-BF16; activations, weights, Adam,"
        " targets, losses, the first layer's forward and the output layer stay fp32; other"
        " devices: fp32);"
        " 'auto' = fp32, except on such a CPU with hidden layers at least 128 wide: there a"
        " probe times both and bf16 is taken if it is 1.2x faster (runtime.json says which).",
    )  # fmt: skip

    @field_validator("device")
    @classmethod
    def _device(cls, v: str) -> str:
        return check_device_name(v)


class ReplayConfig(StrictModel):
    """Replay (rank-based PER of eq. 10 or uniform)."""

    prioritized: bool = Field(True, description="Rank-based PER (True) or uniform replay.")
    alpha: float = Field(0.7, ge=0, description="α of eq. 10 (Schaul et al.'s rank-based value).")
    beta0: float = Field(0.5, ge=0, le=1, description="Initial IS exponent β, annealed to 1.")
    beta_steps: int = Field(100_000, ge=1, description="Sampling calls over which β reaches 1.")
    rerank_fraction: float = Field(
        0.1, gt=0, description="Re-rank an agent when this share of its ranks is out of date."
    )


class CommonStageConfig(StrictModel):
    """The ground server's common training stage (Algorithm 1, lines 3–29; DESIGN.md §3)."""

    enabled: bool = Field(
        True, description="Run a common stage (False: every UAV starts from a fresh agent)."
    )
    kind: CommonKind = Field(
        CommonKind.RRG,
        description="'rrg': the RVSDRL stage (grow the RRG, learn from its edges); 'online': one"
        " shared agent learns from the swarm's own exploring episodes, no RRG (the baselines'"
        " common stage, DESIGN.md §5), for the same number of updates.",
    )  # fmt: skip
    online_updates_per_episode: int = Field(
        50, ge=1,
        description="kind = 'online': updates after each episode of the swarm; the stage runs"
        " iterations × updates_per_iteration / this many episodes (the RRG stage's updates).",
    )  # fmt: skip
    iterations: int = Field(20_000, ge=1, description="N_inc: RRG iterations (one vertex each).")
    updates_per_iteration: int = Field(2, ge=0, description="Agent updates after each iteration.")
    warmup_transitions: int = Field(2_000, ge=0, description="Transitions before the 1st update.")
    zeta: float | None = Field(None, gt=0, description="ζ_RRG; None = Karaman–Frazzoli bound.")
    zeta_scale: float = Field(1.0, gt=0, description="Multiplies the Karaman–Frazzoli bound.")
    sample_margin: float = Field(
        0.0, ge=0, le=0.5,
        description="s_rand from the box grown by this share of its extent per side: edges that"
        " leave the box become out-of-bounds transitions (the paper samples the box: 0).",
    )  # fmt: skip
    step_dist: StepDist = Field(StepDist.UNIFORM, description="Δs_rand: uniform or loguniform.")
    checkpoint_every: int = Field(2_000, ge=1, description="Iterations between checkpoints.")


class DecentralizedConfig(StrictModel):
    """The decentralized stage (Algorithm 1, lines 30–39; DESIGN.md §4)."""

    episodes: int = Field(
        300, ge=0,
        description="N_epi: the most rollout episodes of every UAV; the stop rules"
        " (stop_margin, stop_patience) end a UAV's learning before, on evidence.",
    )  # fmt: skip
    updates_per_episode: int = Field(50, ge=0, description="Agent updates after each episode.")
    warmup_transitions: int = Field(
        256, ge=1, description="Own + common transitions before updates."
    )
    checkpoint_every: int = Field(
        25, ge=1,
        description="Episodes between checkpoints of the stage (each holds every agent's"
        " priorities over the whole common buffer: 9 bytes per common transition and UAV).",
    )  # fmt: skip
    own_fraction: float | None = Field(
        0.1, ge=0, le=1,
        description="Share of each batch drawn from the UAV's own transitions, the rest from the"
        " common buffer (eq. 10 within each part); None = one buffer B_j = B ∪ own (line 33).",
    )  # fmt: skip
    own_until_goal: bool = Field(
        True,
        description="With own_fraction: a UAV whose kept policy reaches the goal (keep_best's"
        " evaluation) draws its whole batch from the common buffer from then on; False: the"
        " own share for all its episodes.",
    )  # fmt: skip
    actor_warmup_episodes: int = Field(
        0, ge=0,
        description="Episodes whose updates train the critics only (the copied actor waits for"
        " the critic to fit the UAV's own transitions). 0 = the paper's joint updates.",
    )  # fmt: skip
    eval_every: int = Field(
        10, ge=0,
        description="Episodes between greedy evaluations during training: every UAV's greedy"
        " policy is flown from its start and logged (also after the last episode); 0 = never.",
    )  # fmt: skip
    keep_best: bool = Field(
        True,
        description="Each UAV keeps the actor and critics of its best greedy evaluation (most of"
        " its starts reached, then the highest greedy return) and ends the stage with them: its"
        " result is the best policy it flew, not its last. False: the last (Algorithm 1).",
    )  # fmt: skip
    stop_patience: int = Field(
        2, ge=0,
        description="A UAV stops learning once its kept policy reaches the goal and its best"
        " greedy return has not risen by more than stop_tol for this many evaluations in a row;"
        " the stage ends when every UAV has stopped, or after `episodes`. 0: every UAV learns"
        " for all episodes (Algorithm 1).",
    )  # fmt: skip
    stop_tol: float = Field(
        0.005, ge=0,
        description="The rise of the best greedy return, relative to it, that stop_patience"
        " counts as progress.",
    )  # fmt: skip
    stop_margin: float | None = Field(
        0.02, ge=0,
        description="A UAV stops learning once its kept policy reaches the goal along a path at"
        " most (1 + stop_margin) × the graph's own shortest route from its start (the common"
        " buffer's free transitions, joined by a free straight segment): its length has"
        " converged to what the graph holds. None: only stop_patience stops a UAV.",
    )  # fmt: skip

    @property
    def stops(self) -> bool:
        """A stop rule ends a UAV's learning before ``episodes``."""
        return bool(self.stop_patience) or self.stop_margin is not None

    @model_validator(mode="after")
    def _evaluated(self) -> DecentralizedConfig:
        if self.eval_every == 0 and (self.keep_best or self.stops):
            raise ValueError(
                f"decentralized.eval_every = 0 with keep_best = {self.keep_best},"
                f" stop_patience = {self.stop_patience} and stop_margin = {self.stop_margin}:"
                " they act on the greedy evaluations; set eval_every > 0, or keep_best ="
                " false, stop_patience = 0 and stop_margin = null"
            )
        return self


class GuidanceConfig(StrictModel):
    """Beyond the paper: what the agents learn from the RRG besides its transitions, and the
    actor terms beyond DDPG's (DESIGN.md §10). All off (``reading = 'as_written'``) is
    Algorithm 1 as written."""

    graph_targets: bool = Field(
        True,
        description="Critic targets of the graph's transitions from a Bellman backup over the"
        " graph itself (refreshed every backup_every iterations) instead of bootstrapped ones.",
    )
    backup_every: int = Field(500, ge=1, description="Common-stage iterations between backups.")
    behaviour_weight: float = Field(
        1.0, ge=0,
        description="Weight of an actor term pulling μ(s) towards the graph's best action at the"
        " transition's start vertex; with it the actor's Q term is divided by its mean |Q| (as"
        " in TD3+BC). 0: the plain DDPG actor loss −Q(s, μ(s)).",
    )  # fmt: skip
    shortcut_hops: int = Field(
        0, ge=0,
        description="> 0: the graph's best action at a vertex is the longest straight step along"
        " its greedy graph path (up to this many edges, ≤ Δs_max, collision-free, no value lost:"
        " common/algorithm/graph_values.shortcut_actions); 0: the single best edge.",
    )  # fmt: skip
    swarm: bool = Field(
        True,
        description="Keep the graph targets and the behaviour term on the common rows of every"
        " batch of the decentralized stage (the server sends them with the buffer).",
    )
    own_targets: OwnTargets = Field(
        OwnTargets.GRAPH,
        description="Critic targets of a UAV's own transitions: 'bootstrap' = r + γ·Q'(s', μ'(s'));"
        " 'graph' (needs swarm) = r + γ·V_G(s'), V_G = one straight step from s' into the RRG,"
        " then the graph's best path (common/algorithm/graph_lookahead.py).",
    )
    own_behaviour: bool = Field(
        True,
        description="The behaviour term also on own rows, towards the graph's best step from the"
        " row's state (needs own_targets = 'graph'): without it nothing guides the actor where"
        " the UAV flies off the graph's vertices (a gap's mouth, a corner), and on the hard"
        " tuning maps the paths were 2-5 % longer and UAVs were lost at narrow passages.",
    )
    own_behaviour_length: bool = Field(
        False,
        description="With own_behaviour: pull the step length too, towards the lookahead step's,"
        " which ends at a graph vertex within reach and so is short where the graph is dense"
        " (greedy steps of 0.16-0.26: long routes then do not fit env.max_steps); False: the"
        " direction only, the length left to the actor's loss and its length bonus.",
    )
    lookahead_neighbours: int = Field(
        16, ge=1, description="Graph vertices nearest to s' tried by own_targets = 'graph'."
    )
    length_bonus: float = Field(
        0.0, ge=0,
        description="Actor-only bonus per unit of the step-length output, common agent (0 ="
        " off). The SCMDP's return cannot prefer a step length; the guided reading's floor on"
        " the step (env.step_min) settles it instead, with shorter paths (docs/RESULTS.md).",
    )  # fmt: skip
    action_reg: float = Field(
        0.0,
        ge=0,
        description="Actor loss penalty on its pre-tanh outputs squared, common agent (0 = off).",
    )
    swarm_length_bonus: float = Field(0.0, ge=0, description="length_bonus of the UAVs' agents.")
    swarm_action_reg: float = Field(
        0.02, ge=0,
        description="action_reg of the UAVs' agents: keeps the step-length output out of tanh"
        " saturation at Δs_min, where no gradient moves it again.",
    )  # fmt: skip


class RunConfig(StrictModel):
    """Everything a training run needs; ``--set section.key=value`` overrides one field."""

    variant: str = Field("rvsddpg", description="Name of the Table I preset this run started from.")
    reading: Reading = Field(
        Reading.GUIDED,
        description="'as_written': Algorithm 1 literally (bootstrapped targets, the plain DDPG"
        " actor loss, one buffer B ∪ own: the fields of presets.READINGS); 'guided': with the"
        " project's graph guidance and actor terms (the defaults of those fields) and a floor"
        " on the step (env.step_min, env.route_step).",
    )  # fmt: skip
    additions: list[str] = Field(
        [],
        description="With reading = 'as_written': the fields of presets.READINGS this run changes"
        " on purpose ('guidance.length_bonus', ...), so that 'as_written + an addition' is named"
        " as such instead of refused; every other field of the reading stays literal.",
    )
    seed: int = Field(0, description="Seed of every random generator of the run.")
    tensorboard: bool = Field(
        False,
        description="Also write every stage's metrics (losses, Q, returns, exploring and greedy"
        " completeness) as TensorBoard scalars beside the JSONL logs (tensorboard --logdir OUT)"
        " (needs the 'tensorboard' extra: pip install 'rvsdrl[tensorboard]').",
    )
    env: EnvConfig = Field(default_factory=EnvConfig, description="The SCMDP task.")
    agent: AgentConfig = Field(default_factory=AgentConfig, description="DDPG of every agent.")
    replay: ReplayConfig = Field(default_factory=ReplayConfig, description="Replay and PER.")
    common: CommonStageConfig = Field(
        default_factory=CommonStageConfig, description="The common stage (lines 3–29)."
    )
    decentralized: DecentralizedConfig = Field(
        default_factory=DecentralizedConfig, description="The decentralized stage (lines 30–39)."
    )
    guidance: GuidanceConfig = Field(
        default_factory=GuidanceConfig, description="Graph guidance beyond the paper (off: none)."
    )

    @field_validator("variant")
    @classmethod
    def _variant(cls, v: str) -> str:
        if v not in VARIANTS:
            raise ValueError(f"use one of {', '.join(VARIANTS)}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _presets(cls, data: Any) -> Any:
        """Old field names migrated, then the presets of the variant and the reading fill the
        fields the data does not set (``common.presets``)."""
        data = migrate_config(data)
        if not isinstance(data, dict):
            return data
        variant = data.get("variant", "rvsddpg")
        reading = data.get("reading", Reading.GUIDED.value)
        reading = reading.value if isinstance(reading, Reading) else reading
        if variant not in VARIANTS or reading not in READINGS:
            return data  # the field validators name the bad value
        data = copy.deepcopy(data)
        for section, fields in preset(variant, reading).items():
            part = data.setdefault(section, {})
            if isinstance(part, dict):
                for name, value in fields.items():
                    part.setdefault(name, value)
        defaults = {k: f.default for k, f in GuidanceConfig.model_fields.items()}
        return swarm_of_common(data, defaults)

    @model_validator(mode="after")
    def _check(self) -> RunConfig:
        written = READINGS[Reading.AS_WRITTEN.value]
        fields_of_reading = [f"{sec}.{name}" for sec, fields in written.items() for name in fields]
        unknown = [a for a in self.additions if a not in fields_of_reading]
        if unknown:
            raise ValueError(
                f"additions = {unknown}: not fields of the as_written reading; use some of"
                f" {', '.join(fields_of_reading)}"
            )
        if self.additions and self.reading is not Reading.AS_WRITTEN:
            raise ValueError(f"additions = {self.additions} needs reading = 'as_written'")
        if self.reading is Reading.AS_WRITTEN:
            for section, fields in written.items():
                for name, value in fields.items():
                    got = getattr(getattr(self, section), name)
                    if f"{section}.{name}" in self.additions:
                        continue
                    if got != value and not (value is None and got is None):
                        raise ValueError(
                            f"reading = 'as_written' has {section}.{name} = {value!r}, this"
                            f" config sets {got!r}: drop that setting, name it in additions,"
                            " or use reading = 'guided'"
                        )
        if (
            self.agent.critic_input is CriticInput.DISPLACEMENT
            and self.env.step_mode is StepMode.FIXED
        ):
            raise ValueError(
                "agent.critic_input = 'displacement' needs env.step_mode = 'variable' (a fixed"
                " step ignores the length output): use agent.critic_input = 'action'"
            )
        return self

    def common_terms(self) -> ActorTerms:
        """The common agent's actor terms beyond DDPG's."""
        return ActorTerms(self.guidance.length_bonus, self.guidance.action_reg)

    def swarm_terms(self) -> ActorTerms:
        """The UAVs' agents' actor terms beyond DDPG's (Agent_j ← Agent_com, line 29)."""
        return ActorTerms(self.guidance.swarm_length_bonus, self.guidance.swarm_action_reg)
