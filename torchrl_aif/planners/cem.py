"""The free energy of Eq. (6) minimised by the cross-entropy method instead of gradients."""

from __future__ import annotations

import torch

from torchrl_aif.modules.world_model import VariationalRNN
from torchrl_aif.planners.common import LatentPlannerBase
from torchrl_aif.utils.attributes import Validated

__all__ = ["CEMLatentPlanner", "cem_search"]


class CEMLatentPlanner(LatentPlannerBase):
    """Goal-directed latents by the cross-entropy method on the free energy of Eq. (6)
    (Han, Doya & Tani, Sect. 2.4), as the authors' later public work plans its latents by an
    evolution strategy.

    Same interface, keys and objective as
    :class:`~torchrl_aif.planners.ActiveInferencePlanner`, without gradients. The search
    variables are the pre-``tanh`` latents ``A^mu_tau`` (``tau = -1..N-1``) and the logits
    ``A^c_tau``, drawn from independent Gaussians per env. Each generation draws
    ``population`` plans, scores them, and refits the Gaussians' means and standard deviations
    to the ``num_elites`` plans of lowest free energy. The posterior scales are not searched:
    they enter Eq. (6) only through the KLs, whose minimum over them is at the prior's own
    scale, so ``F`` is scored at that minimum
    (``KL = 0.5 * ||(z - mu_p) / sigma_p||^2``). The search stops after ``generations``, or
    earlier (``early_stop``) once every sampling standard deviation of ``A^mu`` is below
    ``min_std``. The final elites and the means are the candidates the paper's selection
    (``keep_fraction``, then the smallest expected steps ``l``) chooses from.

    Args:
        world_model (VariationalRNN): the trained model (frozen: scored under ``no_grad``).
        horizon (int, optional): ``N``. Default: 8.
        population (int, optional): plans drawn per generation per env. Default: 256 (the
            authors' later code).
        num_elites (int, optional): plans the Gaussians are refitted to. Default: 32.
        generations (int, optional): most generations per env step. Default: 30.
        init_std (float, optional): initial std of ``A^mu`` (mean 0). Default: 1.0.
        init_logit_std (float, optional): initial std of ``A^c`` (mean 0). Default: 1.0.
        min_std (float, optional): the early-stop threshold. Default: 0.05.
        smoothing (float, optional): weight of the old mean and std in each refit (0 refits
            to the elites alone). Default: 0.0.
        early_stop (bool, optional): Default: ``True``.
        keep_fraction (float, optional): as in ``ActiveInferencePlanner``. Default: 0.5.
        rank_by (str, optional): as in ``ActiveInferencePlanner``. Default: ``"free_energy"``.
        goal_weight (float, optional): as in ``ActiveInferencePlanner``. Default: 1.0.
        prior_min_scale (float, optional): as in ``ActiveInferencePlanner``. Default: 0.0.
        **keys: ``goal``, ``observation_key``, ``goal_key``, ``state_keys``, ``belief_keys``,
            ``z_key``, ``is_init_key``, the diagnostic keys, ``write_predictions``,
            ``max_decoder_rows`` and ``readback``, as in
            :class:`~torchrl_aif.planners.ActiveInferencePlanner`; ``plan_iterations``
            counts generations.

    Memory grows with ``population * (horizon + 1)`` decoder outputs per env; lower the
    population when planning for many envs at once.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_aif.modules import VariationalRNN
        >>> wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=16)
        >>> planner = CEMLatentPlanner(wm, population=64, num_elites=8, generations=5,
        ...                            goal=torch.ones(3))
        >>> td = TensorDict({"observation": torch.zeros(3), "h": torch.zeros(16),
        ...                  "c": torch.zeros(16), "is_init": torch.ones(1, dtype=torch.bool)},
        ...                 [])
        >>> planner(td)["z"].shape
        torch.Size([2])
    """

    population = Validated.positive_int()
    num_elites = Validated.positive_int()
    generations = Validated.positive_int()

    def __init__(
        self,
        world_model: VariationalRNN,
        horizon: int = 8,
        population: int = 256,
        num_elites: int = 32,
        generations: int = 30,
        init_std: float = 1.0,
        init_logit_std: float = 1.0,
        min_std: float = 0.05,
        smoothing: float = 0.0,
        early_stop: bool = True,
        keep_fraction: float = 0.5,
        rank_by: str = "free_energy",
        goal_weight: float = 1.0,
        prior_min_scale: float = 0.0,
        **keys,
    ):
        super().__init__(world_model, horizon=horizon, keep_fraction=keep_fraction,
                         rank_by=rank_by, goal_weight=goal_weight,
                         prior_min_scale=prior_min_scale, **keys)
        self.population, self.num_elites = population, num_elites
        self.generations = generations
        if num_elites > population:
            raise ValueError(f"num_elites ({num_elites}) must not exceed population "
                             f"({population})")
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must lie in [0, 1), got {smoothing}")
        self.init_std, self.init_logit_std = float(init_std), float(init_logit_std)
        self.min_std, self.smoothing = float(min_std), float(smoothing)
        self.early_stop = bool(early_stop)

    @torch.no_grad()
    def _candidates(self, h, c, targets, is_init):
        u, a_c, generation = cem_search(
            self.free_energy, h, c, targets, population=self.population,
            num_elites=self.num_elites, generations=self.generations, init_std=self.init_std,
            init_logit_std=self.init_logit_std, min_std=self.min_std,
            smoothing=self.smoothing, early_stop=self.early_stop)
        return torch.tanh(u), None, a_c, generation


@torch.no_grad()
def cem_search(free_energy, h, c, targets, population=256, num_elites=32, generations=30,
               init_std=1.0, init_logit_std=1.0, min_std=0.05, smoothing=0.0,
               early_stop=True):
    """The cross-entropy search of :class:`CEMLatentPlanner` on ``free_energy`` (a
    :class:`~torchrl_aif.planners.objective.GoalFreeEnergy`) from carried states ``h, c
    [E, H]``.

    Returns ``(u [E, num_elites + 1, N + 1, z_dim], a_c [E, num_elites + 1, N],
    generations)``: the pre-``tanh`` latents ``A^mu`` and the logits ``A^c`` of the last
    generation's elites, in increasing free energy (scored with each posterior scale at the
    prior's), then the final sampling mean; and the generations run.
    """
    n_env, steps, zd = h.shape[0], free_energy.horizon + 1, free_energy.world_model.z_dim
    horizon = free_energy.horizon
    mean_u = h.new_zeros(n_env, 1, steps, zd)
    std_u = torch.full_like(mean_u, init_std)
    mean_c = h.new_zeros(n_env, 1, horizon)
    std_c = torch.full_like(mean_c, init_logit_std)
    generation = 0
    for generation in range(1, generations + 1):  # noqa: B007
        u = mean_u + std_u * torch.randn(n_env, population, steps, zd,
                                         dtype=h.dtype, device=h.device)
        a_c = mean_c + std_c * torch.randn(n_env, population, horizon,
                                           dtype=h.dtype, device=h.device)
        fe = free_energy(h, c, targets, torch.tanh(u), None, a_c).total
        elite = fe.topk(num_elites, -1, largest=False).indices  # sorted: the best first
        u = u.gather(1, elite[..., None, None].expand(-1, -1, steps, zd))
        a_c = a_c.gather(1, elite[..., None].expand(-1, -1, horizon))
        s = smoothing
        mean_u = s * mean_u + (1 - s) * u.mean(1, keepdim=True)
        std_u = s * std_u + (1 - s) * u.std(1, keepdim=True, correction=0)
        mean_c = s * mean_c + (1 - s) * a_c.mean(1, keepdim=True)
        std_c = s * std_c + (1 - s) * a_c.std(1, keepdim=True, correction=0)
        if early_stop and bool((std_u < min_std).all()):
            break
    return torch.cat([u, mean_u], 1), torch.cat([a_c, mean_c], 1), generation
