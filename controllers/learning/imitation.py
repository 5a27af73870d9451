"""Imitation of planned-ibvs: behaviour cloning, then DAgger, on the native vector env.

The learned controller a practitioner tries first: a policy network regressed onto the
analytic controller's actions. :func:`dagger` fills a dataset of (policy input, expert
output) pairs on a :class:`~controllers.learning.vector_training_env.VectorPolicyEnv` built with
``expert=True``; the expert output is what makes the env act as planned-ibvs
(:meth:`~controllers.learning.vector_training_env.VectorPolicyEnv.expert_outputs`):

* round 0 (behaviour cloning): planned-ibvs drives, every decision is labelled;
* rounds 1..K (DAgger, Ross, Gordon & Bagnell 2011): the current policy drives
  (deterministically), planned-ibvs labels the states *the policy* visits, the data are
  aggregated and the policy refitted. Plain cloning trains only on the expert's states,
  so the learner's first mistakes lead it where it has no data; DAgger collects exactly those.

The fit is a mean-squared regression of the policy's Gaussian mean onto the labels, on an
SB3 ``ActorCriticPolicy`` (so the result is an ordinary PPO zip that ``LearnedAgent`` loads
and PPO can fine-tune). The value network is untouched.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BestScore", "dagger", "fit_policy_mean"]


class BestScore:
    """The best evaluation so far, and how many evaluations since it: the best checkpoint and the stopping rule.

    An evaluation's score is ``(success_rate, -final_error_px_median)``, compared lexicographically: more
    successes first, then a smaller median final error. ``update(row)`` returns True when ``row`` beats
    every earlier one (the first always does). ``stale`` counts the evaluations since the best; with
    ``patience`` P > 0, ``exhausted`` is True once P evaluations in a row brought no gain (DAgger "to
    convergence": rounds stop when the evaluation stops improving).
    """

    def __init__(self, patience: int = 0):
        if int(patience) < 0:
            raise ValueError(f"patience must be >= 0 evaluations, got {patience}")
        self.patience = int(patience)
        self.best = None  # the best evaluation row
        self.stale = 0

    @staticmethod
    def score(row: dict) -> tuple:
        err = float(row["final_error_px_median"])
        return float(row["success_rate"]), -err if np.isfinite(err) else -np.inf

    def update(self, row: dict) -> bool:
        if self.best is None or self.score(row) > self.score(self.best):
            self.best, self.stale = dict(row), 0
            return True
        self.stale += 1
        return False

    @property
    def exhausted(self) -> bool:
        return self.patience > 0 and self.stale >= self.patience


def fit_policy_mean(policy, X: np.ndarray, Y: np.ndarray, epochs: int, batch_size: int, lr: float, seed: int) -> float:
    """Fit the Gaussian mean of an SB3 actor-critic ``policy`` to ``Y`` on inputs ``X`` (MSE); returns the last epoch's loss."""
    import torch

    gen = torch.Generator().manual_seed(int(seed))
    x = torch.as_tensor(X, dtype=torch.float32)
    y = torch.as_tensor(Y, dtype=torch.float32)
    params = [p for name, p in policy.named_parameters() if not name.startswith(("value_net", "mlp_extractor.value_net"))]
    opt = torch.optim.Adam(params, lr=lr)
    policy.set_training_mode(True)
    last = float("nan")
    for _ in range(int(epochs)):
        perm = torch.randperm(len(x), generator=gen)
        total, n = 0.0, 0
        for i in range(0, len(x), int(batch_size)):
            idx = perm[i:i + int(batch_size)]
            mean = policy.get_distribution(x[idx]).distribution.mean
            loss = torch.mean((mean - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            n += len(idx)
        last = total / max(n, 1)
    policy.set_training_mode(False)
    return last


def dagger(model, venv, rounds: int, decisions: int, epochs: int = 10, batch_size: int = 1024, lr: float = 1e-3,
           seed: int = 0, on_round=None, stop=None) -> list[dict]:
    """Behaviour cloning (round 0) then ``rounds`` DAgger rounds of ``decisions`` vector steps each.

    ``model`` is an SB3 PPO on ``venv`` (a ``VectorPolicyEnv(..., expert=True)``).
    ``on_round(record)`` is called after each fit with ``{"round", "env_steps", "samples", "loss"}``;
    ``stop()`` returning True ends the run after the current round (a wall-time budget).
    Returns the records.
    """
    if rounds < 0 or decisions < 1:
        raise ValueError(f"dagger needs rounds >= 0 and decisions >= 1, got {rounds} and {decisions}")
    X, Y, history = [], [], []
    obs = venv.reset()
    env_steps = 0
    for k in range(int(rounds) + 1):
        for _ in range(int(decisions)):
            label = venv.expert_outputs()
            X.append(obs.copy())
            Y.append(label)
            act = label if k == 0 else model.predict(obs, deterministic=True)[0]
            venv.step_async(act)
            obs, _, _, infos = venv.step_wait()
            env_steps += sum(int(i["env_steps"]) for i in infos)
        loss = fit_policy_mean(model.policy, np.concatenate(X), np.concatenate(Y), epochs, batch_size, lr, seed + k)
        rec = {"round": k, "env_steps": env_steps, "samples": int(sum(len(x) for x in X)), "loss": loss}
        history.append(rec)
        if on_round is not None:
            on_round(rec)
        if stop is not None and stop():
            break
    return history
