"""The NeuRO agent (DESIGN 4.1): the OracleEgoMap network, a PICNN target set per remaining
target, the robust search planner inside the policy.

Per remaining target ``i`` the features are ``x_i = (one-hot of its category, GRU state h_t)``
(the target slots are the categories set in the ``goal`` observation: one for S-MON, the
remaining ones for U-MON). A :class:`tbro.PICNN` ``g(x_i, m)`` scores location distributions
``m`` on the planner's ``V = E² + 1`` cells; it is trained by the cross-entropy of the logits
``−g(x_i, e_v)`` against the true cell, and its sublevel set ``{m ∈ Δ^V : g(x_i, m) ≤ q}`` with
the conformal ``q`` of :mod:`~tbro_domains.navigation.agents.rollout_calibration` is the target's
uncertainty set. The :class:`~tbro_domains.navigation.planner.SearchPlanner` plays the search game
over these sets and gives ``π_task``; the policy is the mixture of distributions
``π = (1 − λ_b) π_net + λ_b π_task`` (:func:`mixture`), so the log-probability of an action, and
PPO's surrogate, reach the PICNN (and the GRU) through the planner.

Each target's threshold is clamped to ``[min_v g(x_i, e_v) + δ, max_v g(x_i, e_v)]``: above the
upper end the set is the whole simplex already (a convex g is at most its largest vertex value on
Δ), and the lower end keeps the most likely cell in the set, so the game is always feasible
(this only enlarges a set, never uncovers a target). A ``q = +inf`` (no calibration data yet) is
then the whole simplex.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import Tensor, nn

import tbro
from tbro.aggregators import AGGREGATORS
from tbro_domains.navigation.agents.policy import NavPolicy, PolicyConfig
from tbro_domains.navigation.path_library import PathLibrary
from tbro_domains.navigation.planner import VARIANTS, NominalPlanner, Plan, SearchPlanner
from tbro_domains.navigation.planning_grid import check_grid

#: the env-side agent NeuRO builds on
NEURO_ENV_AGENT = "oracleegomap"
#: NeuroConfig.ablation values: the full agent, the nominal planner, estimate-then-optimize
ABLATIONS = ("none", "nominal_planner", "eto")
#: NeuroConfig.task_objective values: the PPO surrogate of the potential-based task stream, or
#: the plans' realized search cost at the true target cells (a decision-focused loss)
TASK_OBJECTIVES = ("potential", "realized")
#: which targets enter the planner's game (``NeuroConfig.plan_gate``)
PLAN_GATES = ("always", "in_grid")
#: how the PPO update clips the gradient norm (``NeuroConfig.grad_clip``)
GRAD_CLIPS = ("global", "per_module")


@dataclass(frozen=True)
class NeuroConfig:
    """NeuRO's settings (paper defaults where it has them: λ_b = 0.2, α = 0.1, (E, τ) = (3, 4)).

    ``task_weight`` λ_b ∈ [0, 1) (0: the planner is off, the baseline's policy); ``alpha`` the
    miscoverage of the target sets; ``E``, ``tau``, ``cell``, ``plan_gamma`` the planning grid,
    horizon, env cells per planning cell and the library's discount; ``plan_every`` k: the
    planner runs on the steps ``t`` of an episode with ``t % k == 0`` and the policy is
    ``π_net`` on the others; ``variant`` the planner (None: S-MON* for S-MON, U-MON* for U-MON),
    ``kappa``, ``block_penalty``, ``found_threshold``, ``success_radius`` (planning cells) its
    parameters (``found_threshold`` 0.8: an untrained PICNN's near-uniform belief puts half its
    mass within one cell of the agent on the 3 × 3 grid, which must not press FOUND);
    ``temperature`` ρ > 0 the smoothing of the differentiable planner of the PPO
    update (and of action selection, see ``act_smoothed``); ``picnn_hidden`` /
    ``picnn_layers`` the PICNN; ``pred_coef`` and ``task_value_coef`` the weights of the
    prediction loss and of the task value head's loss; ``aggregator`` (``"gvm"`` or
    ``"weighted"``) and ``weights`` combine the environment and task PPO surrogates;
    ``calib_capacity`` the calibration buffer's size; ``detach_features`` stops the PICNN's
    gradients at the GRU state; ``act_smoothed`` (default) acts with the smoothed planner too,
    so the behaviour policy is the one PPO differentiates (ratio 1 at the update's start);
    False acts with the exact LP (backend ``"game"``, about a quarter faster) and PPO's ratio
    carries the difference: where the LP has tied optimal plans the two differ most (U-MON on
    tiny houses: 70-78 % of the samples clipped). ``ablation``:
    ``"nominal_planner"`` plans against the point forecast ``softmax(−g(x_i, e_v))`` (no set;
    :class:`~tbro_domains.navigation.planner.NominalPlanner`, entropic smoothing ρ on the
    gradient path) with the same FOUND rule; ``"eto"`` (estimate-then-optimize) stops the task
    gradient at the planner, so the PICNN learns from its prediction loss only.
    ``outside_in_game`` True (DESIGN 4.1) lets nature put mass on the never-detected outside
    cell; False (the default) plays the game on the grid's cells: the set intersected with
    ``m_outside = 0``, i.e. the worst case given that the target is in the grid (the
    calibration, the prediction loss and the FOUND rule still see all ``V`` cells). With the
    outside cell in the game, whenever its vertex is in a target's set (most steps: the true
    cell is outside in 84-98 % of them on the 3 × 3 grid) nature puts all its mass there, every
    plan has the same value and the task gradient to the PICNN is zero (~1e-12 measured in
    training, against ~0.1 for the in-grid game: ``benchmarks/results/neuro_task_gradient.md``).
    ``task_objective`` is the second objective the aggregator combines with the environment's
    PPO surrogate: ``"potential"`` (DESIGN 4.1) the PPO surrogate of the task stream
    ``r_task = γΦ(s') − Φ(s)``, ``Φ = −robust value`` — potential-based, so with an exact
    critic its advantage is 0 for every action (its return from s is −Φ(s) whatever the
    policy) and it carries no signal beyond the critic's error; ``"realized"`` the
    decision-focused task loss: the mean over the update's planned steps of the smoothed
    plan's realized search cost at the true target cells (``SearchPlanner.realized_cost``),
    differentiated through the LP into the PICNN and the GRU — the E2E loss of the storage
    domain, here with the true cell as the data. With ``ablation="eto"`` it has no gradient
    and the environment surrogate is used alone. ``plan_gate``: ``"always"`` (the default) puts
    every remaining target into the game; ``"in_grid"`` only the targets whose calibrated set
    excludes the outside cell (``g(x_i, e_outside) > q``: the set says the target is in the
    planning grid). With the outside cell possible, the in-grid game plans against a
    counterfactual (the target inside the grid, where it is in most steps not), and the game
    with the outside cell gives every plan the same value; the gate lets the planner act only
    where its sets locate the target, and ``π_net`` act elsewhere (a step with no target in
    the game is not planned). ``grad_clip``: ``"global"`` (the default) clips the norm of the
    whole gradient at ``PPOConfig.max_grad_norm``; ``"per_module"`` clips the baseline
    network's parameters and NeuRO's own (the PICNN and the task value head) each at that
    norm, so large gradients of the sets' losses do not shrink the network's PPO step (in the
    pilot, NeuRO's mean total norm per update was 0.6-3.2 against the clip 0.5, scaling every
    step by 0.16-0.8, while the baseline's stayed below 0.5 for its first 75k frames).
    """

    task_weight: float = 0.2
    alpha: float = 0.1
    E: int = 3
    tau: int = 4
    cell: int = 1
    plan_gamma: float = 0.99
    plan_every: int = 1
    variant: str | None = None
    kappa: float | None = None
    block_penalty: float = 1.0
    found_threshold: float = 0.8
    success_radius: int = 1
    temperature: float = 0.1
    picnn_hidden: int = 16
    picnn_layers: int = 2
    pred_coef: float = 0.5
    task_value_coef: float = 0.5
    aggregator: str = "gvm"
    weights: tuple[float, float] = (0.8, 0.2)
    calib_capacity: int = 4096
    detach_features: bool = False
    act_smoothed: bool = True
    ablation: str = "none"
    outside_in_game: bool = False
    task_objective: str = "potential"
    plan_gate: str = "always"
    grad_clip: str = "global"

    def __post_init__(self) -> None:
        tw = self.task_weight
        if isinstance(tw, bool) or not (isinstance(tw, int | float) and 0.0 <= tw < 1.0):
            raise ValueError(f"NeuroConfig.task_weight must be in [0, 1), got {tw!r}")
        if not (isinstance(self.alpha, int | float) and 0.0 < self.alpha < 1.0):
            raise ValueError(f"NeuroConfig.alpha must be in (0, 1), got {self.alpha!r}")
        check_grid(self.E, self.cell)
        for key in ("tau", "plan_every", "picnn_hidden", "picnn_layers", "calib_capacity"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"NeuroConfig.{key} must be a positive int, got {v!r}")
        if self.variant is not None and self.variant not in VARIANTS:
            raise ValueError(f"NeuroConfig.variant must be None or one of {sorted(VARIANTS)}, "
                             f"got {self.variant!r}")
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"NeuroConfig.temperature must be finite and > 0 (the gradient "
                             f"path smooths the LP), got {self.temperature!r}")
        for key in ("pred_coef", "task_value_coef"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"NeuroConfig.{key} must be finite and >= 0, got {v!r}")
        if self.aggregator not in AGGREGATORS:
            raise ValueError(f"NeuroConfig.aggregator must be one of {sorted(AGGREGATORS)}, "
                             f"got {self.aggregator!r}")
        w = tuple(self.weights)
        if len(w) != 2 or not all(np.isfinite(x) and x > 0 for x in w):
            raise ValueError(f"NeuroConfig.weights must be two positive numbers (environment, "
                             f"task), got {self.weights!r}")
        object.__setattr__(self, "weights", tuple(float(x) for x in w))
        if not isinstance(self.outside_in_game, bool):
            raise ValueError(f"NeuroConfig.outside_in_game must be a bool, got "
                             f"{self.outside_in_game!r}")
        for name, choices in (("task_objective", TASK_OBJECTIVES), ("grad_clip", GRAD_CLIPS),
                              ("plan_gate", PLAN_GATES), ("ablation", ABLATIONS)):
            value = getattr(self, name)
            if value not in choices:
                raise ValueError(f"NeuroConfig.{name} must be one of {list(choices)}, got {value!r}")

    def library(self) -> PathLibrary:
        """The planner's path library."""
        return PathLibrary(self.E, self.tau, gamma=self.plan_gamma)

    def resolved_variant(self, task: str) -> str:
        """The planner variant for ``task`` ("smon" / "umon") when ``variant`` is None."""
        if self.variant is not None:
            return self.variant
        return "s_mon_star" if task == "smon" else "u_mon"


class NeuroPolicy(NavPolicy):
    """The OracleEgoMap network plus NeuRO's PICNN and task value head.

    The base network is built first, so under the same torch seed its parameters equal the
    baseline OracleEgoMap agent's (the PICNN and the task head draw their init afterwards).
    """

    def __init__(self, observation_space: spaces.Dict, n_actions: int,
                 config: PolicyConfig | None = None, neuro: NeuroConfig | None = None) -> None:
        super().__init__(observation_space, n_actions, NEURO_ENV_AGENT, config)
        self.neuro = neuro or NeuroConfig()
        self.n_categories = int(observation_space["goal"].shape[0])
        self.n_cells = self.neuro.E ** 2 + 1
        self.x_dim = self.n_categories + self.cfg.hidden
        self.picnn = tbro.PICNN(self.x_dim, self.n_cells, hidden=self.neuro.picnn_hidden,
                                n_layers=self.neuro.picnn_layers)
        self.task_critic = nn.Linear(self.cfg.hidden, 1)
        nn.init.orthogonal_(self.task_critic.weight)
        nn.init.zeros_(self.task_critic.bias)
        #: the calibrated threshold the agent acts with (+inf: no calibration data yet)
        self.register_buffer("q", torch.tensor(float("inf")))

    def neuro_parameters(self) -> list[nn.Parameter]:
        """NeuRO's own parameters (the PICNN and the task value head); the others are the
        baseline network's."""
        return list(self.picnn.parameters()) + list(self.task_critic.parameters())

    def target_features(self, feats: Tensor, cats: Tensor) -> Tensor:
        """``x_i = (one-hot(cats_i), h)``: feats (M, H), cats (M, n) -> (M·n, x_dim)."""
        M, n = cats.shape
        h = feats.detach() if self.neuro.detach_features else feats
        onehot = F.one_hot(cats.clamp_min(0), self.n_categories).to(feats.dtype)
        return torch.cat([onehot, h.unsqueeze(1).expand(M, n, -1)], -1).reshape(M * n, -1)

    def cell_scores(self, x: Tensor) -> Tensor:
        """``g(x, e_v)`` for every cell v: (n, x_dim) -> (n, V); ``−`` these are the logits."""
        n, V = x.shape[0], self.n_cells
        eye = torch.eye(V, dtype=x.dtype)
        return self.picnn(x.repeat_interleave(V, 0), eye.repeat(n, 1)).view(n, V)

    def score(self, x: Tensor, cells: Tensor) -> Tensor:
        """``g(x, e_cell)`` (n,): the nonconformity score of the true cells."""
        return self.picnn(x, F.one_hot(cells, self.n_cells).to(x.dtype))

    def prediction_loss(self, x: Tensor, cells: Tensor) -> Tensor:
        """Cross-entropy of the logits ``−g(x, e_v)`` against the true cells (0 for none)."""
        if x.shape[0] == 0:
            return self.picnn.b_lin[0].bias.sum() * 0.0
        return F.cross_entropy(-self.cell_scores(x), cells)


def target_slots(goal: Tensor, n_slots: int) -> Tensor:
    """(N, n_slots) categories set in the ``goal`` observations (N, k), ascending, −1 padded."""
    N, k = goal.shape
    on = goal > 0.5
    if N and int(on.sum(1).max()) > n_slots:
        raise ValueError(f"a goal observation has more than n_slots = {n_slots} categories set")
    key = torch.where(on, torch.arange(k).expand(N, k), torch.full((N, k), k)).sort(1).values
    if k < n_slots:
        key = torch.cat([key, torch.full((N, n_slots - k), k)], 1)
    cats = key[:, :n_slots]
    return torch.where(cats < k, cats, torch.full_like(cats, -1))


def clamp_threshold(q: float, scores: Tensor, margin: float = 1e-4,
                    lower_cells: int | None = None) -> Tensor:
    """Per target ``clamp(q, min_v g + δ, max_v g)`` over its cell scores (n, V) (see the
    module docstring); differentiable in the scores. ``lower_cells`` takes the minimum over the
    first that many cells only (the grid's cells, when the outside cell is not in the game)."""
    lo = (scores if lower_cells is None else scores[:, :lower_cells]).min(1).values
    hi = scores.max(1).values
    qt = torch.full_like(lo, q)
    return torch.maximum(torch.minimum(qt, hi), lo + margin * (1 + lo.abs()))


def make_planner(neuro: NeuroConfig, picnn: tbro.PICNN, task: str,
                 smooth: bool) -> SearchPlanner | NominalPlanner:
    """The acting planner (exact LP, fast ``"game"`` backend) or, with ``smooth``, the
    differentiable one of the update (``"qp"``, temperature ρ); the nominal planner (exact or
    entropic smoothing ρ) for ``ablation="nominal_planner"``."""
    kw: dict[str, Any] = dict(variant=neuro.resolved_variant(task), kappa=neuro.kappa,
                              block_penalty=neuro.block_penalty,
                              success_radius=neuro.success_radius,
                              found_threshold=neuro.found_threshold)
    if neuro.ablation == "nominal_planner":
        return NominalPlanner(neuro.library(), temperature=neuro.temperature if smooth else 0.0,
                              **kw)
    if smooth:
        kw.update(backend="qp", temperature=neuro.temperature)
    planner = SearchPlanner.from_picnn(neuro.library(), picnn, **kw)
    if not neuro.outside_in_game:  # one more lift row: m_outside ≤ 0 (see exclude_outside)
        planner = SearchPlanner(neuro.library(), planner.n_rows + 1, planner.n_aux, **kw)
    return planner


def exclude_outside(A: Tensor, b: Tensor, n_cells: int) -> tuple[Tensor, Tensor]:
    """The lift ``(A (N, r, V + aux), b (N, r))`` with the row ``m_outside ≤ 0`` appended (the
    outside cell is the last of the ``V = n_cells`` location coordinates)."""
    row = A.new_zeros(A.shape[0], 1, A.shape[2])
    row[:, 0, n_cells - 1] = 1.0
    return torch.cat([A, row], 1), torch.cat([b, b.new_zeros(b.shape[0], 1)], 1)


@dataclass
class TaskPlan:
    """The planner's output for M steps: ``pi_task`` (M, 4) (``π_net`` where nothing was
    planned or the LP failed), the robust ``value`` (M,) (0 there), ``ok`` (M,) whether a plan
    was made, ``beliefs`` (M, n_slots, V) nature's worst case (NaN where none), ``informative``
    (M,) the fraction of the step's targets whose set is smaller than the whole simplex
    (``q < max_v g(x_i, e_v)``; only those carry a task gradient to the PICNN); ``realized``
    (M,) the plan's search cost at the true target cells (``planner.realized_cost``; 0 where
    no plan was made), when ``plan_steps`` was given them, else None; ``gated`` (M,) whether
    some target entered the game (``plan_gate``; with ``"always"``: whether one remains)."""

    pi_task: Tensor
    value: Tensor
    ok: Tensor
    beliefs: Tensor
    informative: Tensor
    realized: Tensor | None = None
    gated: Tensor | None = None


def gate_in_grid(policy: NeuroPolicy, feats: Tensor, cats: Tensor, q: float
                 ) -> tuple[Tensor, Tensor]:
    """``(cats, order)`` for ``plan_gate="in_grid"``: the slots (M, S) whose target's set
    excludes the outside cell (``g(x_i, e_outside) > q``) packed first, −1 for the others, and
    the permutation ``order`` (M, S) with ``packed[:, j] = cats[:, order[:, j]]``. A decision,
    not differentiated."""
    M, S = cats.shape
    V = policy.n_cells
    with torch.no_grad():
        x = policy.target_features(feats, cats)
        outside = F.one_hot(torch.full((M * S,), V - 1), V).to(x.dtype)
        keep = (cats >= 0) & (policy.picnn(x, outside).view(M, S) > q)
    slot = torch.arange(S).expand(M, S)
    order = torch.where(keep, slot, slot + S).argsort(1)
    return torch.where(keep, cats, torch.full_like(cats, -1)).gather(1, order), order


def plan_steps(policy: NeuroPolicy, planner: SearchPlanner | NominalPlanner, feats: Tensor,
               cats: Tensor, blocked: Tensor, pi_net: Tensor, q: float,
               task_gradient: bool = True, cells: Tensor | None = None) -> TaskPlan:
    """Plan for M steps: GRU features (M, H), target slots (M, n_slots) (−1 padded), blocked
    cells (M, V), the network's policy (M, 4), the conformal ``q``. Steps are grouped by their
    number of remaining targets (one LP shape per group); steps with none get ``π_net``.
    ``task_gradient=False`` (ETO) computes the sets without a graph: ``π_task`` then depends on
    the parameters only through the deferred ``π_net``. ``cells`` (M, n_slots), the slots' true
    planning cells (−1: none), adds the plans' realized search cost (``TaskPlan.realized``)."""
    M, S = cats.shape
    V = policy.n_cells
    order = None
    if cells is not None and tuple(cells.shape) != (M, S):
        raise ValueError(f"cells must have shape ({M}, {S}) like cats, got {tuple(cells.shape)}")
    if policy.neuro.plan_gate == "in_grid":
        cats, order = gate_in_grid(policy, feats, cats, q)
        if cells is not None:
            cells = cells.gather(1, order)
    n = (cats >= 0).sum(1)
    pi_task = pi_net.clone()
    value = pi_net.new_zeros(M)
    ok = torch.zeros(M, dtype=torch.bool)
    beliefs = torch.full((M, S, V), float("nan"), dtype=pi_net.dtype)
    informative = torch.zeros(M)
    realized = None if cells is None else pi_net.new_zeros(M, dtype=torch.float64)
    if planner.single_target and bool((n > 1).any()):
        raise ValueError(f"planner variant {planner.variant!r} plans for one target, but a step "
                         f"has {int(n.max())} remaining")
    for nv in sorted(set(n.tolist()) - {0}):
        idx = torch.nonzero(n == nv).squeeze(1)
        with torch.set_grad_enabled(task_gradient and torch.is_grad_enabled()):
            x = policy.target_features(feats[idx], cats[idx, :nv])
            G = policy.cell_scores(x)
            informative[idx] = (q < G.detach().max(1).values).float().view(-1, nv).mean(1)
            nominal = torch.softmax(-G.double(), 1).view(len(idx), nv, V)
            if isinstance(planner, NominalPlanner):
                plan: Plan = planner(nominal, blocked[idx].double())
            else:
                inner = None if policy.neuro.outside_in_game else V - 1
                lift = policy.picnn.lift(x, clamp_threshold(q, G, lower_cells=inner))
                A_, b_ = lift.A, lift.b
                if inner is not None:
                    A_, b_ = exclude_outside(A_, b_, V)
                A = A_.view(len(idx), nv, *A_.shape[1:]).double()
                b = b_.view(len(idx), nv, -1).double()
                plan = planner(A, b, blocked[idx].double(), nominal.detach())
        probs = torch.nan_to_num(plan.action_probs(pi_net[idx].double())).to(pi_net.dtype)
        good = plan.ok
        pi_task[idx] = torch.where(good[:, None], probs, pi_net[idx])
        value[idx] = torch.where(good, torch.nan_to_num(plan.value).to(value.dtype),
                                 torch.zeros_like(value[idx]))
        ok[idx] = good
        if realized is not None:
            with torch.set_grad_enabled(task_gradient and torch.is_grad_enabled()):
                lam = torch.nan_to_num(plan.lam.double())
                cost = planner.realized_cost(lam, cells[idx, :nv], blocked[idx].double())
                realized[idx] = torch.where(good, cost, torch.zeros_like(cost))
        if plan.beliefs is not None:
            beliefs[idx, :nv] = plan.beliefs.detach().to(beliefs.dtype)
    if order is not None:  # back to the slots' own order
        beliefs = torch.empty_like(beliefs).scatter_(1, order[..., None].expand(-1, -1, V),
                                                     beliefs)
    return TaskPlan(pi_task, value, ok, beliefs, informative, realized, n > 0)


def mixture(pi_net: Tensor, pi_task: Tensor, task_weight: float, planned: Tensor) -> Tensor:
    """``π = (1 − λ_b) π_net + λ_b π_task`` on the planned rows, ``π_net`` (bit for bit) on the
    others; rows (…, A) of distributions in, distributions out."""
    mix = (1.0 - task_weight) * pi_net + task_weight * pi_task
    return torch.where(planned.unsqueeze(-1), mix, pi_net)


def mixture_log_prob(logits: Tensor, pi_task: Tensor, task_weight: float, planned: Tensor,
                     actions: Tensor) -> Tensor:
    """``log π(a)`` of the mixture: ``log_softmax`` (the baseline's own number) where not
    planned, ``log`` of the mixture's probability where planned."""
    logp_net = torch.log_softmax(logits, -1).gather(-1, actions[..., None])[..., 0]
    if task_weight == 0.0:
        return logp_net
    mix = mixture(torch.softmax(logits, -1), pi_task, task_weight, planned)
    logp_mix = mix.gather(-1, actions[..., None])[..., 0].clamp_min(1e-30).log()
    return torch.where(planned, logp_mix, logp_net)
