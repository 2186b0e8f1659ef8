"""SB3's ``PPO.train()`` for several same-shaped MLP policies at once, as one stacked computation.

In SCT the two descenders (and the two attackers) have the same network and
the same settings, and their rollouts fill on the same step. SB3 trains them
one after another: per minibatch, some forty small tensor operations each,
whose cost on a CPU is mostly the per-operation overhead. Here their
parameters are stacked along a new first dimension and every layer is one
batched matrix product (``torch.baddbmm``), so K policies take one pass of
operations instead of K. The maths is SB3's, line for line (the comments
name the step of ``PPO.train`` each line does): each policy's own minibatch
order (its NumPy stream), advantage normalisation per minibatch, the clipped
surrogate, the value and entropy terms, its own gradient-norm clip and its
own Adam state. test_engine checks the parameters against SB3's own
``train()``.

Only what it is written for fuses (:func:`fusion_key`): SB3's ``PPO`` with an
``MlpPolicy`` (linear layers and an activation) over a flat ``Box``, a
``Discrete`` action space, Adam, no ``target_kl`` and no ``clip_range_vf``.
Everything else trains through the model's own ``train()``.

Written by hand: no maintained library batches several SB3 models' updates.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import explained_variance

from selfplay import sb3_internals

_LAYERS = (torch.nn.Linear, torch.nn.Tanh, torch.nn.ReLU)  # what an MlpPolicy block is made of


def _layers(seq: torch.nn.Module) -> list[torch.nn.Module] | None:
    """The modules of an MLP block if it is only linear layers and activations, else None."""
    mods = list(seq.children()) if isinstance(seq, torch.nn.Sequential) else [seq]
    return mods if all(isinstance(m, _LAYERS) for m in mods) else None


def network_key(policy) -> tuple | None:
    """Policies with the same key act together in :class:`FusedActor`; None: this one cannot (not a plain
    MlpPolicy over a flat Box with a Discrete action space).

    :param policy: an SB3 policy
    :return: its parameters' names and shapes, its layers' types and its device
    """
    if type(policy) is not ActorCriticPolicy or not isinstance(policy.action_space, spaces.Discrete):
        return None
    if not isinstance(policy.features_extractor, FlattenExtractor):
        return None
    blocks = _blocks(policy)
    if any(_layers(b) is None for b in blocks):
        return None
    return (
        tuple((n, tuple(p.shape)) for n, p in policy.named_parameters()),
        tuple(type(m).__name__ for b in blocks for m in _layers(b) or ()),
        str(policy.device),
    )


def fusion_key(model) -> tuple | None:
    """Models with the same key train together in :func:`train_fused`; None: this one cannot.

    :param model: an SB3 algorithm whose rollout is complete: the key holds its network's, its settings' and its
        rollout's sizes and its learning rate, clip range and Adam step count now; only SB3's own ``PPO`` gets one
    """
    policy = model.policy
    network = network_key(policy)
    if type(model) is not PPO or network is None:
        return None
    if model.target_kl is not None or model.clip_range_vf is not None or type(policy.optimizer) is not torch.optim.Adam:
        return None
    group = policy.optimizer.param_groups[0]
    if len(policy.optimizer.param_groups) != 1 or group["weight_decay"] or group["amsgrad"] or group["maximize"]:
        return None
    steps = {float(s["step"]) for s in policy.optimizer.state.values()} or {0.0}
    progress = sb3_internals.progress_remaining(model)
    return (
        network,
        model.n_epochs,
        model.batch_size,
        model.rollout_buffer.buffer_size * model.rollout_buffer.n_envs,
        float(model.clip_range(progress)),  # type: ignore[operator]  # SB3 types it float | Schedule
        float(model.lr_schedule(progress)),
        model.ent_coef,
        model.vf_coef,
        model.max_grad_norm,
        model.normalize_advantage,
        group["betas"],
        group["eps"],
        tuple(steps),
    )


def _blocks(policy) -> list[torch.nn.Module]:
    """An MlpPolicy's four blocks: the actor's and the critic's MLP, the action head, the value head."""
    return [policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net, policy.action_net, policy.value_net]


def _categorical(logits: torch.Tensor, actions: torch.Tensor | None = None):
    """evaluate_actions' and forward()'s ``Categorical`` over the last dim: (log-probs of ``actions`` or of
    fresh samples, the samples, the entropy: only for given ``actions``, as evaluate_actions needs it), its
    sampling the same ``torch.multinomial`` call."""
    logits = logits - logits.logsumexp(dim=-1, keepdim=True)
    probs = torch.softmax(logits, dim=-1)
    entropy = None
    if actions is None:
        actions = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, True).T.reshape(probs.shape[:-1])
    else:
        entropy = -(torch.clamp(logits, min=torch.finfo(logits.dtype).min) * probs).sum(-1)
    log_prob = logits.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    return log_prob, actions, entropy


class FusedActor:
    """SB3's ``policy(obs)`` (sampled actions, values, log-probs) for policies of one :func:`network_key`, as one
    stacked pass; their actions are drawn by one ``torch.multinomial`` over their rows in policy order, which
    draws what their own calls one after another would. The stacked weights are kept until :meth:`clear`,
    which whoever changes a policy's parameters must call (tensor version counters cannot tell: the fused
    Adam step leaves them as they were)."""

    def __init__(self) -> None:
        self.cache: dict[tuple, list] = {}
        self.shapes: dict[int, tuple[Any, tuple | None]] = {}

    def shape_of(self, driver) -> tuple | None:
        """:func:`network_key` of a driver that is an SB3 policy (None for anything else), remembered.

        :param driver: anything that drives a seat (:meth:`selfplay.acting.Actors.bind`); its key is computed once
            per object
        """
        known = self.shapes.get(id(driver))
        if known is None or known[0] is not driver:  # ids of freed objects are reused
            shape = network_key(driver) if isinstance(driver, BasePolicy) else None
            known = self.shapes[id(driver)] = (driver, shape)
        return known[1]

    def __call__(self, policies: list, obs: list[np.ndarray]) -> list[tuple[torch.Tensor, ...]]:
        """What ``policy(obs)`` returns for each policy: sampled actions, values, log-probs."""
        with torch.no_grad():
            blocks = self._blocks(policies)
            x = torch.as_tensor(np.stack(obs), device=policies[0].device).float().flatten(2)
            logits = _forward(blocks[2], _forward(blocks[0], x))
            values = _forward(blocks[3], _forward(blocks[1], x))
            log_prob, actions, _ = _categorical(logits)
        return [(actions[k], values[k], log_prob[k]) for k in range(len(policies))]

    def greedy(self, policies: list, obs: list[np.ndarray]) -> list[np.ndarray]:
        """What ``policy.predict(obs, deterministic=True)`` returns for each policy (the mode of its Categorical:
        the argmax of its probabilities).

        :param policies: SB3 policies of one :func:`network_key`
        :param obs: one batch of observations per policy, in ``policies``' order, (B_k, ...) each; the batches may
            differ in size
        :return: per policy, its B_k action indices
        """
        rows = max(len(o) for o in obs)
        padded = np.zeros((len(obs), rows, *obs[0].shape[1:]), dtype=np.float32)
        for k, o in enumerate(obs):
            padded[k, : len(o)] = o
        with torch.no_grad():
            blocks = self._blocks(policies)
            x = torch.as_tensor(padded, device=policies[0].device).flatten(2)
            logits = _forward(blocks[2], _forward(blocks[0], x))
            logits = logits - logits.logsumexp(dim=-1, keepdim=True)
            actions = torch.softmax(logits, dim=-1).argmax(dim=-1).cpu().numpy()
        return [actions[k, : len(o)] for k, o in enumerate(obs)]

    def clear(self) -> None:
        """Forget the stacked weights: the policies' parameters have changed."""
        self.cache.clear()

    def _blocks(self, policies: list) -> list:
        key = tuple(id(p) for p in policies)
        if key not in self.cache:
            names = [n for n, _ in policies[0].named_parameters()]
            owned = [dict(p.named_parameters()) for p in policies]
            stacked = {n: torch.stack([own[n] for own in owned]) for n in names}
            self.cache[key] = _stacked_blocks(policies[0], stacked)
        return self.cache[key]


def _forward(blocks: list, x: torch.Tensor) -> torch.Tensor:
    """x (K, B, in) through one stacked MLP block: a batched matmul per linear layer."""
    for layer in blocks:
        if isinstance(layer, tuple):  # (weight (K, out, in), bias (K, out))
            weight, bias = layer
            x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
        else:
            x = layer(x)
    return x


def train_fused(models: list, rng_states: list[dict]) -> list[dict]:
    """``train()`` of every model in ``models`` (all of one :func:`fusion_key`); returns their NumPy streams after.

    :param models: SB3 ``PPO`` models of one :func:`fusion_key`, their rollouts complete and prepared (returns and
        advantages computed)
    :param rng_states: per model, in ``models``' order, the state of NumPy's global generator
        (``np.random.get_state(legacy=False)``) its minibatches are shuffled with; the list is updated in place and
        returned (the global generator itself is left as it was)
    """
    first = models[0]
    policies = [m.policy for m in models]
    for m in models:  # SB3: set_training_mode, then _update_learning_rate (which logs train/learning_rate)
        m.policy.set_training_mode(True)
        sb3_internals.update_learning_rate(m, m.policy.optimizer)
    clip_range = float(first.clip_range(sb3_internals.progress_remaining(first)))
    names = [n for n, _ in first.policy.named_parameters()]
    owned = [dict(p.named_parameters()) for p in policies]
    stacked = {n: torch.stack([own[n].detach() for own in owned]).requires_grad_() for n in names}
    optimizer = _stacked_adam(policies, names, stacked)
    blocks = _stacked_blocks(first.policy, stacked)
    stats: dict[str, list] = {k: [] for k in ("entropy", "pg", "value", "clip", "kl")}
    loss = torch.zeros(len(models))
    outer = np.random.get_state(legacy=False)
    for _epoch in range(first.n_epochs):
        epoch_batches = []
        for k, m in enumerate(models):  # each policy shuffles its own buffer with its own stream, as SB3 does
            np.random.set_state(rng_states[k])
            epoch_batches.append(list(m.rollout_buffer.get(m.batch_size)))
            rng_states[k] = np.random.get_state(legacy=False)
        stats["kl"] = []  # SB3 logs the last epoch's approx_kl
        for minibatch in zip(*epoch_batches):
            loss = _minibatch_step(first, blocks, minibatch, clip_range, optimizer, list(stacked.values()), stats)
        for m in models:
            sb3_internals.add_updates(m, 1)  # SB3: _n_updates += 1 per epoch
    np.random.set_state(outer)
    _unstack(policies, names, stacked, optimizer)
    for k, m in enumerate(models):
        _log(m, {key: [v[k] for v in vals] for key, vals in stats.items()}, float(loss[k]), clip_range)
    return rng_states


def _minibatch_step(first, blocks, minibatch, clip_range, optimizer, params, stats) -> torch.Tensor:
    """One minibatch of every policy: SB3's loss per policy, their sum backpropagated, per-policy clip, Adam."""
    obs = torch.stack([b.observations for b in minibatch]).flatten(2)  # FlattenExtractor
    actions = torch.stack([b.actions.long().flatten() for b in minibatch])
    old_log_prob = torch.stack([b.old_log_prob for b in minibatch])
    advantages = torch.stack([b.advantages for b in minibatch])
    returns = torch.stack([b.returns for b in minibatch])
    logits = _forward(blocks[2], _forward(blocks[0], obs))  # evaluate_actions
    values = _forward(blocks[3], _forward(blocks[1], obs)).squeeze(-1)
    log_prob, _, entropy = _categorical(logits, actions)
    if first.normalize_advantage and advantages.shape[1] > 1:
        advantages = (advantages - advantages.mean(1, keepdim=True)) / (advantages.std(1, keepdim=True) + 1e-8)
    ratio = torch.exp(log_prob - old_log_prob)
    policy_loss = -torch.min(advantages * ratio, advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean(
        1
    )
    value_loss = ((returns - values) ** 2).mean(1)  # F.mse_loss
    entropy_loss = -entropy.mean(1)
    loss = policy_loss + first.ent_coef * entropy_loss + first.vf_coef * value_loss
    with torch.no_grad():
        log_ratio = log_prob - old_log_prob
        stats["kl"].append(((torch.exp(log_ratio) - 1) - log_ratio).mean(1).numpy())
        stats["clip"].append((torch.abs(ratio - 1) > clip_range).float().mean(1).numpy())
    stats["pg"].append(policy_loss.detach().numpy())
    stats["value"].append(value_loss.detach().numpy())
    stats["entropy"].append(entropy_loss.detach().numpy())
    optimizer.zero_grad()
    loss.sum().backward()  # each policy's parameters get the gradient of its own loss
    _clip_grad_norms(params, first.max_grad_norm)
    optimizer.step()
    return loss.detach()


def _clip_grad_norms(params: list[torch.Tensor], max_norm: float) -> None:
    """``clip_grad_norm_`` of each policy: the norm over its own slice of every stacked gradient."""
    grads = [p.grad for p in params if p.grad is not None]
    per_tensor = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads], dim=1)  # (K, tensors)
    total = torch.linalg.vector_norm(per_tensor, dim=1)
    coef = torch.clamp(max_norm / (total + 1e-6), max=1.0)
    for g in grads:
        g.mul_(coef.view(-1, *([1] * (g.dim() - 1))))


def _stacked_blocks(policy, stacked: dict[str, torch.Tensor]) -> list[list]:
    """The policy's four MLP blocks with each linear layer's stacked (weight, bias)."""
    where = {id(p): n for n, p in policy.named_parameters()}
    out: list[list] = []
    for block in _blocks(policy):
        layers: list[Any] = []
        for m in _layers(block) or ():
            if isinstance(m, torch.nn.Linear):
                layers.append((stacked[where[id(m.weight)]], stacked[where[id(m.bias)]]))
            else:
                layers.append(m)
        out.append(layers)
    return out


def _stacked_adam(policies, names: list[str], stacked: dict[str, torch.Tensor]) -> torch.optim.Adam:
    """One Adam over the stacked parameters, its state the stacked states of the policies' own Adams
    (Adam is elementwise: with equal settings and step counts it is each policy's own)."""
    group = policies[0].optimizer.param_groups[0]
    optimizer = torch.optim.Adam(
        list(stacked.values()), lr=group["lr"], betas=group["betas"], eps=group["eps"], fused=group.get("fused")
    )
    owned = [dict(p.named_parameters()) for p in policies]
    for n in names:
        states = [p.optimizer.state.get(own[n]) for p, own in zip(policies, owned)]
        if states[0]:
            optimizer.state[stacked[n]] = {
                "step": states[0]["step"].clone(),
                "exp_avg": torch.stack([s["exp_avg"] for s in states]),
                "exp_avg_sq": torch.stack([s["exp_avg_sq"] for s in states]),
            }
    return optimizer


def _unstack(policies, names: list[str], stacked: dict[str, torch.Tensor], optimizer: torch.optim.Adam) -> None:
    """Write the trained stacked parameters and Adam states back into each policy and its own Adam."""
    for k, policy in enumerate(policies):
        own = dict(policy.named_parameters())
        with torch.no_grad():
            for n in names:
                own[n].copy_(stacked[n][k])
        for n in names:
            state = optimizer.state[stacked[n]]
            policy.optimizer.state[own[n]] = {
                "step": state["step"].clone(),
                "exp_avg": state["exp_avg"][k].clone(),
                "exp_avg_sq": state["exp_avg_sq"][k].clone(),
            }


def _log(model, stats: dict[str, list], last_loss: float, clip_range: float) -> None:
    """What SB3's ``train()`` logs at its end."""
    buffer = model.rollout_buffer
    logger = model.logger
    logger.record("train/entropy_loss", float(np.mean(stats["entropy"])))
    logger.record("train/policy_gradient_loss", float(np.mean(stats["pg"])))
    logger.record("train/value_loss", float(np.mean(stats["value"])))
    logger.record("train/approx_kl", float(np.mean(stats["kl"])))
    logger.record("train/clip_fraction", float(np.mean(stats["clip"])))
    logger.record("train/loss", last_loss)
    logger.record("train/explained_variance", explained_variance(buffer.values.flatten(), buffer.returns.flatten()))
    logger.record("train/n_updates", sb3_internals.add_updates(model, 0), exclude="tensorboard")
    logger.record("train/clip_range", clip_range)
