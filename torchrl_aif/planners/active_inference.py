"""Goal-directed planning by active inference: error regression on the latents (Sect. 2.4).

:class:`ActiveInferencePlanner` finds its candidate plans the paper's way: gradient descent
(RMSProp) on ``A^mu``, ``A^sigma``, ``A^c`` (appendix A.2.3); the tensordict plumbing it shares
with the other planners is :class:`~torchrl_aif.planners.common.LatentPlannerBase`.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn
from torch.profiler import record_function

from torchrl_aif.modules.world_model import VariationalRNN
from torchrl_aif.planners.cem import cem_search
from torchrl_aif.planners.common import LatentPlannerBase
from torchrl_aif.planners.objective import GoalFreeEnergy
from torchrl_aif.utils.attributes import Validated

__all__ = ["ActiveInferencePlanner", "LatentPlannerBase"]  # the base re-exported from common


def _softplus_inverse(scale: torch.Tensor) -> torch.Tensor:
    """``A^sigma`` whose ``softplus`` is ``scale`` (> 0), without overflow."""
    return scale + torch.log(-torch.expm1(-scale))


class _PlanObjective(nn.Module):
    """``theta -> F`` for flat plan tensors; a module so that the frozen weights can be passed
    in detached with ``torch.func.functional_call`` (no weight gradients are built). The
    settings (horizon, goal weight, decoder rows) are read from ``free_energy``, the planner's
    :class:`~torchrl_aif.planners.objective.GoalFreeEnergy`."""

    def __init__(self, world_model, free_energy: GoalFreeEnergy):
        super().__init__()
        self.world_model = world_model
        self.__dict__["free_energy"] = free_energy  # not a module: holds no weights of its own

    def split(self, theta):
        """``(A^mu, A^sigma [..., N + 1, z_dim], A^c [..., N])`` of flat plans."""
        steps, zd = self.free_energy.horizon + 1, self.world_model.z_dim
        n = steps * zd
        lead = theta.shape[:-1]
        return (theta[..., :n].reshape(*lead, steps, zd),
                theta[..., n:2 * n].reshape(*lead, steps, zd), theta[..., 2 * n:])

    def forward(self, theta, h, c, targets):
        a_mu, a_sigma, a_c = self.split(theta)
        return self.free_energy(h, c, targets, torch.tanh(a_mu), F.softplus(a_sigma), a_c,
                                world_model=self.world_model).total


def _functional_objective(module, params, theta, h, c, targets):
    return torch.func.functional_call(module, params, (theta, h, c, targets))


def _functional_step(module, params, theta, square_avg, h, c, targets, lr, decay, eps):
    """One RMSProp step on the plan, written functionally so that ``torch.compile`` fuses the
    forward pass, its gradient and the update into one graph; the same arithmetic as
    :meth:`ActiveInferencePlanner._eager_step`."""

    def total(theta):
        free_energy = _functional_objective(module, params, theta, h, c, targets)
        return free_energy.sum(), free_energy

    grad, free_energy = torch.func.grad(total, has_aux=True)(theta)
    square_avg = square_avg * decay + grad * grad * (1 - decay)
    theta = theta - lr * grad / (square_avg.sqrt() + eps)
    return theta, square_avg, free_energy


class ActiveInferencePlanner(LatentPlannerBase):
    """Goal-directed latents by active inference (error regression), Han, Doya & Tani,
    "Goal-Directed Planning by Reinforcement Learning and Active Inference", Sect. 2.4, Eq. (6)
    and appendix A.2.3.

    At env step ``t``, from the carried state ``h_{t-2}``, the observation ``x_t`` and the goal
    observation ``x_goal``, a batch of ``num_candidates`` plans per env is optimised with the
    model's weights frozen. A plan holds ``A^mu_tau``, ``A^sigma_tau`` for
    ``tau = -1, 0, ..., N-1`` and ``A^c_tau`` for ``tau = 0..N-1``;
    ``z_{t+tau} = tanh(A^mu_tau)`` (no sampling), ``sigma_tau = softplus(A^sigma_tau)`` (used
    only in the KLs) and ``c = softmax(A^c)``. They minimise

        F = KL(q(z_{t-1}) || p(z_{t-1} | h_{t-2})) - log p(x_t | dec(h_{t-1}))
            + sum_{tau=0}^{N-1} [ KL(q(z_{t+tau}) || p(z_{t+tau} | h_{t+tau-1}))
                                  - c_tau log p(x_goal | dec(h_{t+tau})) ]

    (with ``goal_weight`` beta != 1, the goal terms ``- c_tau log p(x_goal | ...)`` are
    multiplied by beta), with ``h_{t-1} = LSTM(z_{t-1}, h_{t-2})``,
    ``h_{t+tau} = LSTM(z_{t+tau}, h_{t+tau-1})``
    (:func:`~torchrl_aif.planners.objective.plan_free_energy`), by RMSProp. The plans of
    lower free energy are kept (``keep_fraction``), and among them the one with the smallest
    expected steps to the goal ``l = sum_tau c_tau (tau + 1)``
    (:func:`~torchrl_aif.planners.objective.select_plan`). Its ``tanh(A^mu_0)`` replaces ``z``
    and its ``LSTM(tanh(A^mu_{-1}), h_{t-2})`` replaces the belief state: in
    :func:`~torchrl_aif.modules.make_acting_policy` it sits after the prior step, and the
    actor then acts from ``h_t = LSTM(z_t, h_{t-1})``.

    The weights stay frozen: the objective runs with detached views of the parameters
    (``torch.func.functional_call``) under a local ``torch.enable_grad()`` (collectors run under
    ``no_grad``), and gradients are taken with ``torch.autograd.grad`` w.r.t. the plan only, so
    no weight gradient is computed and no ``.grad`` is ever left on the model. The decoder and
    the likelihood run once per iteration on all ``N + 1`` steps of all plans of all envs; only
    the LSTM recursion loops over steps. The cost of an env step is ``iterations`` forward and
    backward passes of the decoder on ``(N + 1) * num_candidates`` rows per env (about 0.95
    GFLOP per iteration and env for the maze model; ``benchmarks/planner.py``).

    Initialisation: ``A^mu ~ N(0, init_mu_std^2)`` (with 1, ``tanh`` spreads the candidates
    over most of the latent box [-1, 1], where the prior means live; the candidates differ in
    where they start, which is what the batch is for), ``A^sigma ~ N(init_sigma_mean,
    init_sigma_std^2)`` (random as in the paper; with 0 and 1 the scales start in roughly
    softplus(+-2) = [0.13, 2.1], the range of the prior's), ``A^c = 0`` (uniform ``c``).

    Args:
        world_model (VariationalRNN): the trained model; its ``rnn``, ``prior`` and
            ``decoder`` (``forward``, ``log_prob``, ``mean``) are used, never updated.
        horizon (int, optional): ``N``, the future steps planned. Default: 8 (the paper's).
        num_candidates (int, optional): plans optimised in parallel per env from different
            random starts. Default: 16 (the paper's batch size).
        iterations (int, optional): RMSProp steps per env step. Default: 1000.
        lr (float, optional): RMSProp learning rate. Default: 0.005.
        decay (float, optional): RMSProp decay of the squared-gradient average (``alpha`` in
            ``torch.optim.RMSprop``). Default: 0.9.
        eps (float, optional): RMSProp's ``eps`` (PyTorch's convention: added to the root).
            Default: 1e-8.
        keep_fraction (float, optional): share of candidates (lowest free energy) among which
            the quickest plan is chosen; in (0, 1]. Default: 0.5 (the paper's half).
        rank_by (str, optional): what the kept share is lowest in: ``"free_energy"``, the
            plan's ``F``; or ``"goal"``, its goal term alone (the KLs left out of the
            ranking, not of the optimisation). Default: ``"free_energy"``.
        goal_weight (float, optional): ``beta`` multiplying the goal term
            ``-sum_tau c_tau log p(x_goal | ...)`` in ``F`` (the precision of the goal
            preference against the KLs to the habitual prior); > 0. Default: 1.0 (Eq. (6)).
        prior_min_scale (float, optional): floor on the prior's scale in the KLs (the
            precision of the habitual prior the plan is held to); 0 keeps the model's prior,
            Eq. (6). Default: 0.0.
        init_mu_std (float, optional): std of the random ``A^mu``. Default: 1.0.
        init_sigma_mean (float, optional): mean of the random ``A^sigma``. Default: 0.0.
        init_sigma_std (float, optional): std of the random ``A^sigma``. Default: 1.0.
        prior_init_fraction (float, optional): share of the candidates whose ``A^mu`` starts
            at the habitual plan instead (``atanh`` of the prior means along the rollout that
            feeds each prior mean back, plus ``N(0, prior_init_std^2)``); the others stay
            random. 0 is the paper's. Default: 0.0.
        prior_init_std (float, optional): Default: 0.3.
        habit_candidate (bool, optional): add, every step, one candidate that is the habit's
            own plan left unoptimised: ``A^mu`` the prior means along the rollout that feeds
            each mean back (as for ``prior_init_fraction``), ``A^sigma`` the prior's scales
            there (so its KLs are zero), and only its ``A^c`` optimised. It is ranked and
            selected with the others (``num_candidates + 1`` in all), so the habit's plan is
            taken where it already reaches the goal soonest among the plans kept. Not the
            paper's. Default: ``False``.
        cem_starts (int, optional): candidates (after the prior starts) that start, every step,
            at the best elites of a cross-entropy search on the same free energy
            (:func:`~torchrl_aif.planners.cem.cem_search`): their ``A^mu`` and ``A^c`` the
            elites', their ``A^sigma`` the prior's scales along each elite's rollout (the
            scales the search scored them at). The gradient then refines them with the
            others. A global search puts starts in basins that the habit's plan and random
            starts do not reach; 0 is the paper's. Not the paper's. Default: 0.
        cem_population (int, optional): the search's plans per generation. Default: 256.
        cem_elites (int, optional): its elites per generation; >= ``cem_starts``.
            Default: 32.
        cem_generations (int, optional): its generations per step. Default: 16.
        warm_start (bool, optional): start each env's candidates from its previous call's
            plans shifted by one step (the new last step drawn afresh; envs with ``is_init``
            and a changed batch start afresh). Off in the paper. Default: ``False``.
        early_stop (bool, optional): stop when, over ``early_stop_window`` iterations, the
            best free energy of every env improved by less than ``early_stop_rtol`` of its
            magnitude. Default: ``False``.
        early_stop_window (int, optional): Default: 50.
        early_stop_rtol (float, optional): Default: 1e-3.
        compile (bool, optional): run each iteration (the free energy, its gradient by
            ``torch.func.grad`` and the RMSProp update) as one ``torch.compile``d graph; falls
            back to eager, with a warning, where compilation fails. The first call for each
            number of envs compiles (about a minute on a small CPU); the same plan up to
            float rounding. Default: ``False``.
        goal (torch.Tensor, optional): a fixed goal observation ``[*obs]`` or ``[*batch,
            *obs]`` to use instead of reading ``goal_key``. Default: ``None``.
        observation_key (NestedKey, optional): ``x_t``. Default: ``"observation"``.
        goal_key (NestedKey, optional): the goal observation (uint8 like the observation, or
            float). Default: ``"goal_observation"``.
        state_keys (pair of NestedKey, optional): the carried ``h_{t-2}``, ``c_{t-2}``.
            Default: ``("h", "c")``.
        belief_keys (pair of NestedKey, optional): where the refreshed ``h_{t-1}``,
            ``c_{t-1}`` are written. Default: ``("belief_h", "belief_c")``.
        z_key (NestedKey, optional): where ``z_t`` is written. Default: ``"z"``.
        is_init_key (NestedKey, optional): episode-start flag. Default: ``"is_init"``.
        free_energy_key (NestedKey, optional): the chosen plan's ``F``. Default:
            ``"plan_free_energy"``.
        goal_nll_key (NestedKey, optional): its goal term
            ``-sum_tau c_tau log p(x_goal | dec(h_{t+tau}))``. Default: ``"plan_goal_nll"``.
        goal_weights_key (NestedKey, optional): its ``c``, ``[N]``. Default:
            ``"plan_goal_weights"``.
        expected_steps_key (NestedKey, optional): its ``l``. Default:
            ``"plan_expected_steps"``.
        predictions_key (NestedKey, optional): its predicted observations ``x_{t+1..t+N}``
            (the decoder's mean), ``[N, *obs]``. Default: ``"plan_predictions"``.
        iterations_key (NestedKey, optional): iterations actually run. Default:
            ``"plan_iterations"``.
        write_predictions (bool, optional): write ``predictions_key``. Default: ``True``.
        max_decoder_rows (int, optional): most states (plans times steps) per decoder call;
            with many envs, calls on a few hundred frames stay in the CPU caches and beat one
            call on thousands (measured: 4608 states in one call took twice as long as in
            calls of 288-576). ``None``: one call. Default: 512 (one env's 16 x 9 states in
            one call).
        readback (bool, optional): write as ``z_t`` not the chosen plan's ``tanh(A^mu_0)``
            but the posterior mean for the frame the model predicts from it,
            ``loc q(. | h_{t-1}, enc(dec(LSTM(z_t, h_{t-1}))))`` (:meth:`read_back`): the
            latent the model would infer had it seen the plan's next frame. Not the paper's.
            Default: ``False``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_aif.modules import VariationalRNN
        >>> wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32)
        >>> planner = ActiveInferencePlanner(wm, iterations=5)
        >>> obs_shape = wm.obs_shape  # (C, 16, 16)
        >>> td = TensorDict({
        ...     "observation": torch.zeros(2, *obs_shape, dtype=torch.uint8),
        ...     "goal_observation": torch.full((2, *obs_shape), 255, dtype=torch.uint8),
        ...     "h": torch.zeros(2, 32), "c": torch.zeros(2, 32),
        ...     "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> td = planner(td)
        >>> td["z"].shape, td["belief_h"].shape, td["plan_goal_weights"].shape
        (torch.Size([2, 4]), torch.Size([2, 32]), torch.Size([2, 8]))
        >>> td["plan_predictions"].shape == (2, 8, *obs_shape)
        True
    """

    num_candidates = Validated.positive_int()
    iterations = Validated.positive_int()
    early_stop_window = Validated.positive_int()
    cem_population = Validated.positive_int()
    cem_elites = Validated.positive_int()
    cem_generations = Validated.positive_int()

    def __init__(
        self,
        world_model: VariationalRNN,
        horizon: int = 8,
        num_candidates: int = 16,
        iterations: int = 1000,
        lr: float = 0.005,
        decay: float = 0.9,
        eps: float = 1e-8,
        keep_fraction: float = 0.5,
        rank_by: str = "free_energy",
        goal_weight: float = 1.0,
        prior_min_scale: float = 0.0,
        init_mu_std: float = 1.0,
        init_sigma_mean: float = 0.0,
        init_sigma_std: float = 1.0,
        prior_init_fraction: float = 0.0,
        prior_init_std: float = 0.3,
        habit_candidate: bool = False,
        cem_starts: int = 0,
        cem_population: int = 256,
        cem_elites: int = 32,
        cem_generations: int = 16,
        warm_start: bool = False,
        early_stop: bool = False,
        early_stop_window: int = 50,
        early_stop_rtol: float = 1e-3,
        compile: bool = False,
        **keys,
    ):
        super().__init__(world_model, horizon=horizon, keep_fraction=keep_fraction,
                         rank_by=rank_by, goal_weight=goal_weight,
                         prior_min_scale=prior_min_scale, **keys)
        if not (math.isfinite(lr) and lr > 0) or not 0.0 <= decay < 1.0:
            raise ValueError(f"need lr > 0 and decay in [0, 1), got lr={lr}, decay={decay}")
        self.num_candidates, self.iterations = num_candidates, iterations
        self.lr, self.decay, self.eps = float(lr), float(decay), float(eps)
        self.init_mu_std, self.init_sigma_mean = float(init_mu_std), float(init_sigma_mean)
        self.init_sigma_std = float(init_sigma_std)
        if not 0.0 <= prior_init_fraction <= 1.0 or prior_init_std < 0:
            raise ValueError("need prior_init_fraction in [0, 1] and prior_init_std >= 0, got "
                             f"{prior_init_fraction}, {prior_init_std}")
        self.prior_init_fraction, self.prior_init_std = (float(prior_init_fraction),
                                                         float(prior_init_std))
        if not isinstance(habit_candidate, bool):
            raise TypeError("habit_candidate must be a bool, got "
                            f"{type(habit_candidate).__name__}")
        self.habit_candidate = habit_candidate
        if isinstance(cem_starts, bool) or not isinstance(cem_starts, int) or cem_starts < 0:
            raise ValueError(f"cem_starts must be an int >= 0, got {cem_starts!r}")
        self.cem_population, self.cem_elites = cem_population, cem_elites
        self.cem_generations = cem_generations
        if cem_starts > cem_elites or cem_elites > cem_population:
            raise ValueError("need cem_starts <= cem_elites <= cem_population, got "
                             f"{cem_starts}, {cem_elites}, {cem_population}")
        if self.num_prior_starts + cem_starts > num_candidates:
            raise ValueError(
                f"cem_starts ({cem_starts}) plus the prior starts ({self.num_prior_starts}, "
                f"prior_init_fraction={prior_init_fraction}) exceed num_candidates "
                f"({num_candidates})")
        self.cem_starts = cem_starts
        self.warm_start, self.early_stop = bool(warm_start), bool(early_stop)
        self.early_stop_window, self.early_stop_rtol = early_stop_window, early_stop_rtol
        # not a registered submodule: the world model's weights appear once in state_dict()
        self.__dict__["objective"] = _PlanObjective(world_model, self.free_energy)
        self.compile = bool(compile)
        self._compiled = None
        self._previous_plan: torch.Tensor | None = None

    @property
    def num_prior_starts(self) -> int:
        """How many candidates (the first ones) start at the habit's plan at an episode's start
        (every step without ``warm_start``): ``round(prior_init_fraction * num_candidates)``."""
        return round(self.prior_init_fraction * self.num_candidates)

    @property
    def plan_size(self) -> int:
        """Numbers per candidate: ``A^mu``, ``A^sigma`` (``(N + 1) * z_dim`` each), ``A^c``."""
        return 2 * (self.horizon + 1) * self.world_model.z_dim + self.horizon

    def random_plan(self, shape, device="cpu", dtype=torch.float32) -> torch.Tensor:
        """Flat plans ``[*shape, plan_size]`` drawn as the planner's own initial candidates
        (``A^mu``, ``A^sigma``, ``A^c`` concatenated; :meth:`split_plan` splits them)."""
        return self._random_plan(shape, device, dtype)

    def split_plan(self, theta: torch.Tensor):
        """``(A^mu, A^sigma [..., N + 1, z_dim], A^c [..., N])`` of flat plans ``theta``."""
        return self.objective.split(theta)

    def plan_objective(self, theta, h, c, targets) -> torch.Tensor:
        """Eq. (6) ``F [E, K]`` of flat plans ``theta [E, K, plan_size]`` from carried states
        ``h, c [E, H]`` and :meth:`~torchrl_aif.planners.objective.GoalFreeEnergy.targets`;
        differentiable in ``theta`` only (the world model's weights enter detached)."""
        return _functional_objective(self.objective, self._frozen_params(), theta, h, c,
                                     targets)

    def _random_plan(self, shape, device, dtype):
        steps, zd = self.horizon + 1, self.world_model.z_dim
        a_mu = torch.randn(*shape, steps * zd, device=device, dtype=dtype) * self.init_mu_std
        a_sigma = (torch.randn(*shape, steps * zd, device=device, dtype=dtype)
                   * self.init_sigma_std + self.init_sigma_mean)
        a_c = torch.zeros(*shape, self.horizon, device=device, dtype=dtype)
        return torch.cat([a_mu, a_sigma, a_c], -1)

    @torch.no_grad()
    def _prior_rollout(self, h, c):
        """The habit's plan: ``A^mu``, ``atanh`` of the prior means along the rollout that
        feeds each prior mean back into the LSTM, from ``h_{t-2}``, and the ``A^sigma`` whose
        ``softplus`` is the prior's scales there, floored as the KLs floor them; each
        ``[E, (N + 1) * z_dim]``."""
        h_t, c_t, locs, scales = h, c, [], []
        for _ in range(self.horizon + 1):
            h_t, c_t, _, loc, scale = self.world_model.prior_step(h_t, c_t, sample=False)
            locs.append(loc)
            scales.append(scale)
        a_mu = torch.atanh(torch.stack(locs, -2).clamp(-0.999, 0.999)).flatten(-2)
        return a_mu, self._scored_sigma(torch.stack(scales, -2).flatten(-2))

    def _scored_sigma(self, scale: torch.Tensor) -> torch.Tensor:
        """``A^sigma`` whose ``softplus`` is the prior's ``scale`` floored as the KLs floor it
        (``prior_min_scale``), so that a plan at the prior's means has zero KL."""
        return _softplus_inverse(scale.clamp_min(max(1e-6, self.free_energy.prior_min_scale)))

    @torch.no_grad()
    def _cem_starts(self, h, c, targets):
        """Flat plans ``[E, cem_starts, plan_size]`` at the best elites of a CEM search."""
        u, a_c, _ = cem_search(self.free_energy, h, c, targets,
                               population=self.cem_population, num_elites=self.cem_elites,
                               generations=self.cem_generations)
        u, a_c = u[:, : self.cem_starts], a_c[:, : self.cem_starts]
        # the prior's scales along each elite's rollout from h_{t-2}: its KLs as scored
        z = torch.tanh(u)
        h_t = h.unsqueeze(1).expand(*z.shape[:2], h.shape[-1])
        c_t = c.unsqueeze(1).expand_as(h_t)
        scales = []
        for k in range(z.shape[-2]):
            scales.append(self.world_model.prior(h_t)[1])
            h_t, c_t = self.world_model.rnn(z[..., k, :], h_t, c_t)
        a_sigma = self._scored_sigma(torch.stack(scales, -2))  # its KLs, as scored
        return torch.cat([u.flatten(-2), a_sigma.flatten(-2), a_c], -1)

    def _initial_plan(self, h, c, is_init, targets=None):
        n_env, device, dtype = h.shape[0], h.device, h.dtype
        theta = self._random_plan((n_env, self.num_candidates), device, dtype)
        n_prior = self.num_prior_starts
        # one rollout of the habit's plan serves the prior starts and the habit's candidate
        habitual = self._prior_rollout(h, c) if n_prior or self.habit_candidate else None
        if n_prior:
            n = (self.horizon + 1) * self.world_model.z_dim
            noise = torch.randn(n_env, n_prior, n, device=device, dtype=dtype)
            theta[:, :n_prior, :n] = habitual[0].unsqueeze(1) + self.prior_init_std * noise
        theta = self._warm(theta, is_init)
        if self.cem_starts:  # made afresh every step, after the warm start
            if targets is None:
                raise ValueError("cem_starts needs the plan's targets to search on")
            theta[:, n_prior: n_prior + self.cem_starts] = self._cem_starts(h, c, targets)
        if self.habit_candidate:  # made afresh every step, never warm-started; A^c = 0
            a_c = torch.zeros(n_env, self.horizon, device=device, dtype=dtype)
            theta = torch.cat([theta, torch.cat([*habitual, a_c], -1).unsqueeze(1)], 1)
        return theta

    def _warm(self, theta, is_init):
        prev = self._previous_plan
        if not self.warm_start or prev is None or prev.shape != theta.shape:
            return theta
        # shift by one step: the old z_t becomes the new z_{t-1} (it re-explains x_{t+1})
        a_mu, a_sigma, a_c = self.objective.split(prev)
        f_mu, f_sigma, f_c = self.objective.split(theta)
        shifted = torch.cat([torch.cat([a_mu[..., 1:, :], f_mu[..., -1:, :]], -2).flatten(-2),
                             torch.cat([a_sigma[..., 1:, :], f_sigma[..., -1:, :]],
                                       -2).flatten(-2),
                             torch.cat([a_c[..., 1:], f_c[..., -1:]], -1)], -1)
        return torch.where(is_init.view(-1, 1, 1), theta, shifted)

    def _frozen_params(self) -> dict[str, torch.Tensor]:
        """The world model's current weights, detached: no weight gradient is ever built."""
        world_model = self.objective.world_model
        params = {f"world_model.{name}": p.detach()
                  for name, p in world_model.named_parameters()}
        params.update({f"world_model.{name}": b for name, b in world_model.named_buffers()})
        return params

    def _eager_step(self, params, theta, square_avg, h, c, targets):
        """One RMSProp step on the plan (``theta`` updated in place); returns ``F`` before it."""
        with torch.enable_grad():
            theta.requires_grad_(True)
            free_energy = _functional_objective(self.objective, params, theta, h, c, targets)
            with record_function("ActiveInferencePlanner/backward"):
                (grad,) = torch.autograd.grad(free_energy.sum(), theta)
        with torch.no_grad(), record_function("ActiveInferencePlanner/rmsprop"):
            # torch.optim.RMSprop's update, on the plan only
            square_avg.mul_(self.decay).addcmul_(grad, grad, value=1 - self.decay)
            theta.addcdiv_(grad, square_avg.sqrt().add_(self.eps), value=-self.lr)
        return theta.detach(), square_avg, free_energy.detach()

    def _step_fn(self):
        """The iteration: eager, or the whole of it (free energy, its gradient by
        ``torch.func.grad`` and the RMSProp update) as one ``torch.compile``d graph."""
        if not self.compile:
            return self._eager_step
        if self._compiled is None:
            self._compiled = torch.compile(_functional_step, dynamic=False)
        compiled = self._compiled

        def guarded(params, theta, square_avg, h, c, targets):
            if self.compile:
                try:
                    return compiled(self.objective, params, theta, square_avg, h, c, targets,
                                    self.lr, self.decay, self.eps)
                except Exception as err:  # no compiler or an unsupported backend: run eagerly
                    warnings.warn(f"torch.compile failed ({type(err).__name__}: {err}); "
                                  "planning eagerly", stacklevel=2)
                    self.compile = False
            return self._eager_step(params, theta, square_avg, h, c, targets)

        return guarded

    def _candidates(self, h, c, targets, is_init):
        step, params = self._step_fn(), self._frozen_params()
        theta = self._initial_plan(h, c, is_init, targets)
        square_avg = torch.zeros_like(theta)
        # the habit's candidate keeps its A^mu, A^sigma: only its A^c is optimised
        fixed = theta[:, -1, : self.plan_size - self.horizon].clone() \
            if self.habit_candidate else None
        best_history = []
        iterations = 0
        for iterations in range(1, self.iterations + 1):  # noqa: B007
            theta, square_avg, free_energy = step(params, theta, square_avg, h, c, targets)
            if fixed is not None:
                with torch.no_grad():
                    theta[:, -1, : fixed.shape[-1]] = fixed
            if self.early_stop and self._converged(free_energy, best_history, iterations):
                break
        theta = theta.detach()
        if self.warm_start:  # the optimised candidates only
            self._previous_plan = theta[:, : self.num_candidates].clone()
        a_mu, a_sigma, a_c = self.objective.split(theta)
        return torch.tanh(a_mu), F.softplus(a_sigma), a_c, iterations

    def _converged(self, free_energy, history, iteration) -> bool:
        if iteration % self.early_stop_window:
            return False
        best = free_energy.detach().min(-1).values
        history.append(best)
        if len(history) < 2:
            return False
        previous = history[-2]
        return bool(((previous - best) <= self.early_stop_rtol * previous.abs()).all())
