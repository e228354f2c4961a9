"""The robust search planner (DESIGN 4.1): a zero-sum search game over a path library, one LP.

The agent picks a mixed strategy ``λ ∈ Δ^K`` over the paths of a :class:`PathLibrary`; nature
picks, for every remaining target ``i``, the worst location distribution ``m_i`` in its calibrated
set ``Ω_i = {m ∈ Δ^V : g_θ(x_i, m) ≤ q}`` (a PICNN sublevel set, given by its exact lift
``A_i [m; σ] ≤ b_i``, intersected with the simplex):

    U-MON*:  min_{λ∈Δ^K}  Σ_i max_{m_i∈Ω_i} (Wᵀλ)ᵀ m_i + cᵀλ         (all remaining targets)
    S-MON*:  the same with the current target only and c = κ·ℓ(P) (+ penalties); S-MON#: κ = 0

``W`` is the library's constant matrix of discounted non-detection weights and ``c`` prices path
length and paths through cells the agent's map shows as blocked. The nominal problem (``m_i`` a
parameter) goes through the core's robust-counterpart builder (:func:`tbro.robust_counterpart`),
which replaces each inner max by its LP dual — one exact LP, DPP in ``(A_i, b_i, c)`` — and the
LP becomes a :class:`tbro.RobustLayer`. Outputs (:class:`Plan`): ``λ*``, the robust value, the
worst-case distributions ``m_i*`` (nature's equilibrium strategy: the multipliers of the dual's
equality rows, i.e. ``∂value/∂(Wᵀλ)`` — the belief heatmap) and the task action distribution.

Differentiability. The value's gradient w.r.t. ``(A_i, b_i, c)`` is exact (the KKT adjoint of an
LP equals the envelope derivative ``∂v/∂b_i = ξ_i``, ``∂v/∂A_i = −ξ_i [m_i*; σ_i*]ᵀ``,
``∂v/∂c = λ*``). ``λ*`` itself is piecewise constant in the data, so ``temperature = ρ > 0``
adds ``½ρ‖λ‖²`` to the agent's side of the game (backends ``"qp"`` / ``"dense"``): the plan
becomes unique and Lipschitz in the data and the smoothed value converges to the LP value as
ρ → 0 (``tests/domains/navigation/test_planner.py``). Only the plan is smoothed: nature's side
(the support-function certificate ``ξ_i, ν_i, η_i`` of each set) stays exact up to the tiny
:data:`CERTIFICATE_SMOOTHING` that makes the problem strictly convex. (Smoothing every
variable of the LP instead, as a first version did, penalises ``‖ξ_i‖²``: the certificate then
leans on the simplex multiplier, the set's rows drop out of the solution, the beliefs stop being
distributions, and the task gradient to the PICNN fell to ~1e-11.)

Actions (``π_task``): the first move of each path maps to an action of the MultiON agent —
ahead → forward, left / right → turn left / right, back → half to each turn, stay → FOUND when
the belief puts at least ``found_threshold`` of a target's mass within ``success_radius`` of the
agent (FOUND is then the task-optimal action), otherwise the stay mass is deferred to the
network's policy (:meth:`Plan.action_probs`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import torch
from torch import nn

import tbro
from tbro_domains.navigation.game_solver import GameSolver, WarmStart, solve_game
from tbro_domains.navigation.path_library import AHEAD, BACK, LEFT, RIGHT, STAY, PathLibrary

#: planner variants: which targets enter the game and the default length price κ
VARIANTS = {"u_mon": 0.0, "s_mon_star": 0.05, "s_mon_sharp": 0.0}
#: ``"game"``: row generation on nature's LP (fast, exact value gradient); ``"qp"``: the builder's
#: LP through :class:`tbro.RobustLayer` (needed for ``temperature > 0``); ``"dense"``: the same
#: LP through the layer's batched dense backend (the whole batch at once in torch, CPU or GPU);
#: ``"cvxpylayers"``: the reference
PLANNER_BACKENDS = ("game", "qp", "dense", "cvxpylayers")
#: the backends that smooth (``temperature > 0``) and return nature's worst case (duals)
SMOOTHING_BACKENDS = ("qp", "dense")
#: ½ε‖·‖² over all of the smoothed game's variables: makes the QP strictly convex, so nature's
#: certificate, the solution and its gradient are unique (without it, degenerate members gave the
#: ``qp`` and ``dense`` backends different, equally valid subgradients); biases the value by
#: O(ε‖ξ‖²) ≈ 1e-5 on the planner's tests
CERTIFICATE_SMOOTHING = 1e-6
#: MultiON actions
FOUND, FORWARD, TURN_LEFT, TURN_RIGHT = range(4)


@dataclass
class Plan:
    """A batch of plans. Shapes: B members, K paths, n targets, V cells.

    ``lam`` (B, K) the mixed strategy over paths, ``value`` (B,) the robust value, ``ok`` (B,)
    whether the member's LP solved (failed members are NaN, e.g. an empty set), ``beliefs``
    (B, n, V) nature's worst-case distributions (``None`` where the backend returns no duals),
    ``move_probs`` (B, 5) the mass of each first move (stay, ahead, back, left, right),
    ``found`` (B,) whether FOUND is the task-optimal action.
    """

    lam: torch.Tensor
    value: torch.Tensor
    ok: torch.Tensor
    beliefs: torch.Tensor | None
    move_probs: torch.Tensor
    found: torch.Tensor

    def action_probs(self, pi_net: torch.Tensor | None = None) -> torch.Tensor:
        """``π_task`` over the 4 MultiON actions (B, 4); every row sums to 1.

        The stay mass is FOUND where :attr:`found`, else it goes to ``pi_net`` (B, 4) when given,
        else it is spread over the three moves in proportion to their mass (uniformly if none).
        """
        mp = self.move_probs
        moves = torch.stack([torch.zeros_like(mp[:, 0]),
                             mp[:, AHEAD],
                             mp[:, LEFT] + 0.5 * mp[:, BACK],
                             mp[:, RIGHT] + 0.5 * mp[:, BACK]], dim=1)
        stay = mp[:, STAY]
        if pi_net is not None:
            if pi_net.shape != moves.shape:
                raise ValueError(f"pi_net must have shape {tuple(moves.shape)}, got "
                                 f"{tuple(pi_net.shape)}")
            deferred = stay.unsqueeze(1) * pi_net
        else:
            tot = moves.sum(1, keepdim=True)
            share = torch.where(tot > 1e-12, moves / tot.clamp_min(1e-12),
                                torch.tensor([0.0, 1 / 3, 1 / 3, 1 / 3], dtype=mp.dtype))
            deferred = stay.unsqueeze(1) * share
        found = torch.zeros_like(moves)
        found[:, FOUND] = stay
        f = self.found.unsqueeze(1)
        return moves + torch.where(f, found, deferred)


def _check_variant(variant: str, kappa: float | None) -> float:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    if variant == "s_mon_sharp" and kappa not in (None, 0.0):
        raise ValueError("variant 's_mon_sharp' is S-MON with kappa = 0; use 's_mon_star' for "
                         "a length price")
    k = VARIANTS[variant] if kappa is None else float(kappa)
    if k < 0 or not np.isfinite(k):
        raise ValueError(f"kappa must be a finite number >= 0, got {kappa!r}")
    return k


class _PlannerBase(nn.Module):
    """What the robust and the nominal planner share: the library, costs, the FOUND rule."""

    def __init__(self, library: PathLibrary, variant: str = "u_mon", kappa: float | None = None,
                 block_penalty: float = 1.0, success_radius: int = 0,
                 found_threshold: float = 0.5) -> None:
        super().__init__()
        if not isinstance(library, PathLibrary):
            raise TypeError(f"library must be a PathLibrary, got {type(library).__name__}")
        if block_penalty < 0 or not np.isfinite(block_penalty):
            raise ValueError(f"block_penalty must be a finite number >= 0, got {block_penalty!r}")
        if not (0.0 < found_threshold <= 1.0):
            raise ValueError(f"found_threshold must be in (0, 1], got {found_threshold!r}")
        self.library = library
        self.variant = variant
        self.kappa = _check_variant(variant, kappa)
        self.block_penalty = float(block_penalty)
        self.found_threshold = float(found_threshold)
        self.success_radius = int(success_radius)
        lib = library
        self.register_buffer("_length", torch.as_tensor(lib.length, dtype=torch.float64))
        self.register_buffer("_visits", torch.as_tensor(lib.visits.toarray()))
        self.register_buffer("_moves", torch.as_tensor(lib.move_matrix()))
        self.register_buffer("_success", torch.as_tensor(lib.within(success_radius),
                                                         dtype=torch.float64))
        self.register_buffer("_W", torch.as_tensor(lib.W))

    @property
    def single_target(self) -> bool:
        """S-MON variants plan for the current target only."""
        return self.variant != "u_mon"

    def costs(self, batch: int, blocked: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor:
        """``c = κ·ℓ(P) + block_penalty · (blocked cells entered)``, shape (B, K)."""
        c = (self.kappa * self._length).to(dtype).expand(batch, -1)
        if blocked is not None:
            V = self.library.V
            if blocked.shape != (batch, V):
                raise ValueError(f"blocked must have shape ({batch}, {V}), got "
                                 f"{tuple(blocked.shape)}")
            c = c + self.block_penalty * blocked.to(dtype) @ self._visits.to(dtype).T
        return c

    def realized_cost(self, lam: torch.Tensor, cells: torch.Tensor,
                      blocked: torch.Tensor | None = None) -> torch.Tensor:
        """``J(λ, e_c) = Σ_i W[:, c_i]ᵀλ + cᵀλ`` (B,): the discounted search cost the mixed plan
        ``λ`` (B, K) actually incurs when target ``i`` is at its true cell ``c_i`` (``cells``
        (B, n), −1 for an empty slot, which adds nothing) — the plan's task loss under the true
        data (the decision-focused counterpart of the robust value, which is its worst case over
        the sets). Without the smoothing term ρ/2‖λ‖² of the differentiable planner."""
        B, K = lam.shape
        V = self.library.V
        if K != self.library.K:
            raise ValueError(f"lam must have {self.library.K} paths per row, got {K}")
        if cells.ndim != 2 or cells.shape[0] != B:
            raise ValueError(f"cells must have shape ({B}, n), got {tuple(cells.shape)}")
        if bool((cells >= V).any()) or bool((cells < -1).any()):
            raise ValueError(f"cells must be in [-1, {V - 1}] (−1: no target), got values in "
                             f"[{int(cells.min())}, {int(cells.max())}]")
        have = cells >= 0
        onehot = torch.nn.functional.one_hot(cells.clamp_min(0), V).to(lam.dtype)
        located = (onehot * have.unsqueeze(-1).to(lam.dtype)).sum(1)              # (B, V)
        J = located @ self._W.to(lam.dtype).T + self.costs(B, blocked, lam.dtype)  # (B, K)
        return (lam * J).sum(1)

    def found_mask(self, beliefs: torch.Tensor | None) -> torch.Tensor:
        """FOUND is task-optimal where some planned target's belief mass within the success
        radius reaches ``found_threshold`` (the current target only for S-MON). Without a
        belief (the reference backend and no ``nominal``) FOUND is never offered."""
        if beliefs is None:  # the reference backend returns no beliefs: FOUND never offered
            return torch.zeros(0, dtype=torch.bool)
        mass = torch.nan_to_num(beliefs.detach()) @ self._success.to(beliefs.dtype)  # (B, n)
        return (mass >= self.found_threshold).any(1)

    def _plan(self, lam: torch.Tensor, value: torch.Tensor, ok: torch.Tensor,
              beliefs: torch.Tensor | None, nominal: torch.Tensor | None) -> Plan:
        found = self.found_mask(nominal if nominal is not None else beliefs)
        if found.numel() == 0:
            found = torch.zeros_like(ok)
        move_probs = lam @ self._moves.to(lam.dtype)
        return Plan(lam, value, ok, beliefs, move_probs, found & ok)

    def _check_nominal(self, nominal: torch.Tensor | None, batch: int, n: int) -> None:
        if nominal is not None and nominal.shape != (batch, n, self.library.V):
            raise ValueError(f"nominal must have shape ({batch}, {n}, {self.library.V}), got "
                             f"{tuple(nominal.shape)}")


class SearchPlanner(_PlannerBase):
    """The robust planner: one LP per decision, built by the robust-counterpart builder.

    ``n_rows`` and ``n_aux`` describe the PICNN lift of each target's set (rows of ``A_i`` and
    auxiliary coordinates beyond the ``V`` location coordinates: :meth:`from_picnn` reads them
    off a :class:`tbro.PICNN`). ``backend`` (:data:`PLANNER_BACKENDS`): ``"game"`` solves the LP
    exactly by row generation on its dual (:mod:`~tbro_domains.navigation.game_solver`, the
    fast default); ``"qp"`` solves the builder's LP through :class:`tbro.RobustLayer` (HiGHS +
    KKT adjoint; it smooths); ``"dense"`` the same LP by the layer's batched dense backend (it
    smooths too; the GPU path); ``"cvxpylayers"`` is the reference. ``temperature`` is
    the quadratic smoothing ρ (0: the exact LP). One LP / solver per number of targets, built on
    first use. ``solver_args`` go to the game solver (``initial``, ``add``, ``tol``) or to the
    layer.
    """

    def __init__(self, library: PathLibrary, n_rows: int, n_aux: int, variant: str = "u_mon",
                 kappa: float | None = None, block_penalty: float = 1.0,
                 backend: str = "game", temperature: float = 0.0, success_radius: int = 0,
                 found_threshold: float = 0.5, solver_args: dict[str, Any] | None = None) -> None:
        super().__init__(library, variant, kappa, block_penalty, success_radius, found_threshold)
        if int(n_rows) != n_rows or n_rows < 1:
            raise ValueError(f"n_rows must be a positive integer, got {n_rows!r}")
        if int(n_aux) != n_aux or n_aux < 0:
            raise ValueError(f"n_aux must be an integer >= 0, got {n_aux!r}")
        if temperature < 0 or not np.isfinite(temperature):
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature!r}")
        if backend not in PLANNER_BACKENDS:
            raise ValueError(f"backend must be one of {PLANNER_BACKENDS}, got {backend!r}")
        if temperature and backend not in SMOOTHING_BACKENDS:
            raise ValueError(f"temperature (quadratic smoothing) needs a backend in "
                             f"{SMOOTHING_BACKENDS}, got {backend!r}")
        self.n_rows, self.n_aux = int(n_rows), int(n_aux)
        self.backend = backend
        self.temperature = float(temperature)
        self.solver_args = dict(solver_args or {})
        self._games: dict[int, _Game] = {}
        self._solvers: dict[int, GameSolver] = {}
        self.last_active: list[np.ndarray] = []
        self.last_warm: list[WarmStart | None] = []
        self.last_failures: list[str] = []

    @classmethod
    def from_picnn(cls, library: PathLibrary, picnn: tbro.PICNN, **kw: Any) -> SearchPlanner:
        """A planner for the sets of ``picnn`` (which scores location distributions, y_dim = V)."""
        if picnn.y_dim != library.V:
            raise ValueError(f"picnn.y_dim must be the number of planning cells V = "
                             f"{library.V}, got {picnn.y_dim}")
        dtype = next(picnn.parameters()).dtype
        with torch.no_grad():
            lift = picnn.lift(torch.zeros(1, picnn.x_dim, dtype=dtype), 0.0)
        return cls(library, lift.n_rows, lift.n_aux, **kw)

    def game(self, n_targets: int) -> _Game:
        """The LP (and its layer) for ``n_targets`` targets, built once."""
        if n_targets not in self._games:
            self._games[n_targets] = _Game(self.library, n_targets, self.n_rows, self.n_aux,
                                           self.backend, self.temperature, self.solver_args)
        return self._games[n_targets]

    def solver(self, n_targets: int) -> GameSolver:
        """The row-generation solver (backend ``"game"``) for ``n_targets`` targets."""
        if n_targets not in self._solvers:
            self._solvers[n_targets] = GameSolver(self.library, n_targets, self.n_rows,
                                                  self.n_aux, **self.solver_args)
        return self._solvers[n_targets]

    def forward(self, A: torch.Tensor, b: torch.Tensor, blocked: torch.Tensor | None = None,
                nominal: torch.Tensor | None = None,
                warm: Sequence[WarmStart | np.ndarray | None] | None = None) -> Plan:
        """Plan for a batch: ``A`` (B, n, n_rows, V + n_aux), ``b`` (B, n, n_rows) are the
        targets' lifts (for S-MON, n = 1: the current target); ``blocked`` (B, V) optional;
        ``nominal`` (B, n, V) optional point forecasts (used by the FOUND rule instead of the
        worst-case beliefs); ``warm`` (backend ``"game"``), per member, where to start its row
        generation: the previous step's :attr:`last_warm` (its path rows and simplex basis) or
        path indices — exact either way, only faster."""
        V = self.library.V
        if A.ndim != 4 or A.shape[2:] != (self.n_rows, V + self.n_aux):
            raise ValueError(f"A must have shape (B, n, {self.n_rows}, {V + self.n_aux}), got "
                             f"{tuple(A.shape)}")
        B, n = A.shape[:2]
        if b.shape != (B, n, self.n_rows):
            raise ValueError(f"b must have shape ({B}, {n}, {self.n_rows}), got {tuple(b.shape)}")
        if n < 1 or (self.single_target and n != 1):
            raise ValueError(f"variant {self.variant!r} plans for "
                             f"{'exactly 1 (the current)' if self.single_target else '>= 1'} "
                             f"target(s); got n = {n}")
        self._check_nominal(nominal, B, n)
        c = self.costs(B, blocked, A.dtype)
        if self.backend == "game":
            solver = self.solver(n)
            value, lam, beliefs, ok = solve_game(solver, A, b, c, None if warm is None
                                                 else list(warm))
            self.last_failures = list(solver.last_reasons)
            self.last_active = list(solver.last_active)
            self.last_warm = list(solver.last_warm)
        else:
            game = self.game(n)
            lam, value, ok, beliefs = game.solve(A, b, c)
            self.last_failures = list(game.layer.last_failures)
        return self._plan(lam, value, ok, beliefs, nominal)


class _Game:
    """The LP of one planner configuration, from the nominal game through the builder."""

    def __init__(self, library: PathLibrary, n: int, n_rows: int, n_aux: int, backend: str,
                 temperature: float, solver_args: dict[str, Any]) -> None:
        lib = library
        K, V = lib.K, lib.V
        self.lam = cp.Variable(K, nonneg=True, name="plan")
        self.cost = cp.Parameter(K, name="path_cost")
        self.locations = [cp.Parameter(V, name=f"target{i}_location") for i in range(n)]
        z = lib.Gamma * np.ones(V) - lib.D.T @ self.lam  # Wᵀλ on the simplex, W = Γ1 − D
        objective = sum(z @ m for m in self.locations) + self.cost @ self.lam
        if temperature:  # smooth the plan only, not nature's certificate (module docstring)
            objective = objective + 0.5 * temperature * cp.sum_squares(self.lam)
        self.nominal = cp.Problem(cp.Minimize(objective), [cp.sum(self.lam) == 1])
        self.sets = [tbro.PICNNSet(V, n_rows, n_aux, simplex=True, name=f"target{i}")
                     for i in range(n)]
        self.robust = tbro.robust_counterpart(self.nominal, self.locations, self.sets)
        params = self.robust.parameters
        assert [p.id for p in params[: 2 * n]] == [p.id for s in self.sets for p in s.parameters]
        assert params[-1].id == self.cost.id
        self.layer = tbro.RobustLayer(self.robust.problem, params, [self.lam], backend=backend,
                                      smoothing=CERTIFICATE_SMOOTHING if temperature else 0.0,
                                      solver_args=solver_args)
        # the dual's equality rows "A_mᵀξ + ν1 − η = Wᵀλ" of each target: multipliers = m_i*
        self.belief_rows = [self._belief_constraint(s) for s in self.sets]

    def _belief_constraint(self, uset: tbro.PICNNSet) -> cp.Constraint:
        for con in self.robust.problem.constraints:
            if (isinstance(con, cp.constraints.Zero) or type(con).__name__ == "Equality") \
                    and con.size == uset.n \
                    and uset.A.id in {p.id for p in con.parameters()} \
                    and any(v.name() == "simplex_dual" for v in con.variables()):
                return con
        raise RuntimeError("the support constraint of a target set was not found")

    def solve(self, A: torch.Tensor, b: torch.Tensor, c: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        n = A.shape[1]
        tensors: list[torch.Tensor] = []
        for i in range(n):
            tensors += [A[:, i], b[:, i]]
        res = self.layer(*tensors, c)
        beliefs = None
        if self.layer.backend_name in SMOOTHING_BACKENDS:
            beliefs = torch.stack([self.layer.dual_values(con) for con in self.belief_rows], 1)
            beliefs = beliefs.to(A.dtype)
        return res.solution[0], res.value, res.ok, beliefs


class NominalPlanner(_PlannerBase):
    """The ablation: the same game with each target's set shrunk to its point forecast ``m̂_i``.

    Then nature has no choice and the LP is solved exactly by enumeration: ``λ*`` is uniform over
    the paths minimising ``J(P) = Σ_i w(P)ᵀ m̂_i + c(P)`` (ties within ``tie_tol``), or, with
    ``temperature = T > 0``, the entropic smoothing ``λ = softmax(−J / T)`` (differentiable in
    ``m̂``; → the LP solution as T → 0).
    """

    def __init__(self, library: PathLibrary, variant: str = "u_mon", kappa: float | None = None,
                 block_penalty: float = 1.0, temperature: float = 0.0, success_radius: int = 0,
                 found_threshold: float = 0.5, tie_tol: float = 1e-9) -> None:
        super().__init__(library, variant, kappa, block_penalty, success_radius, found_threshold)
        if temperature < 0 or not np.isfinite(temperature):
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature!r}")
        self.temperature = float(temperature)
        self.tie_tol = float(tie_tol)

    def path_values(self, locations: torch.Tensor, blocked: torch.Tensor | None = None
                    ) -> torch.Tensor:
        """``J(P)`` for every path, (B, K), for location distributions (B, n, V)."""
        B = locations.shape[0]
        return locations.sum(1) @ self._W.to(locations.dtype).T + self.costs(B, blocked,
                                                                              locations.dtype)

    def forward(self, locations: torch.Tensor, blocked: torch.Tensor | None = None) -> Plan:
        """Plan against point forecasts ``locations`` (B, n, V), each row a distribution."""
        V = self.library.V
        if locations.ndim != 3 or locations.shape[2] != V:
            raise ValueError(f"locations must have shape (B, n, {V}), got "
                             f"{tuple(locations.shape)}")
        n = locations.shape[1]
        if n < 1 or (self.single_target and n != 1):
            raise ValueError(f"variant {self.variant!r} plans for "
                             f"{'exactly 1' if self.single_target else '>= 1'} target(s); "
                             f"got n = {n}")
        if bool((locations < -1e-9).any()) or bool(
                ((locations.sum(-1) - 1).abs() > 1e-6).any()):
            raise ValueError("locations must be probability distributions over the V cells")
        J = self.path_values(locations, blocked)
        if self.temperature > 0:
            lam = torch.softmax(-J / self.temperature, dim=1)
            value = (lam * J).sum(1)
        else:
            best = J.min(1, keepdim=True).values
            ties = (J <= best + self.tie_tol * (1 + best.abs())).to(J.dtype)
            lam = ties / ties.sum(1, keepdim=True)
            value = best.squeeze(1)
        ok = torch.ones(J.shape[0], dtype=torch.bool)
        return self._plan(lam, value, ok, locations, None)


def stack_lifts(lifts: Sequence[tbro.PolyhedralLift]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(A, b)`` of shape (B, n, …) from one :class:`tbro.PolyhedralLift` per target."""
    if not lifts:
        raise ValueError("lifts must hold at least one target's lift")
    return torch.stack([lf.A for lf in lifts], 1), torch.stack([lf.b for lf in lifts], 1)
