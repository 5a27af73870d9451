"""Learned policies (stable-baselines3 PPO or SAC) as agents of the common protocol.

``LearnedAgent("policy.zip")`` loads a policy written by ``vs-train`` and acts
like any controller (``reset``/``act``/``predict``, batches), so
``vs-bench --controllers planned-ibvs,path/to/policy.zip`` compares them on the
same episodes. The zip carries its own description in an extra member
``vs_env_policy.json`` (SB3 ignores it when loading):

    {"algo": "PPO" | "SAC", "preprocessing": "image-relative-v1" | "image-relative-v2" | "none",
     "residual": null | "gain" | "additive", "residual_bound": float, "decision_every": int,
     "action": "twist" | "error-scaled", "error_scale_px": float (default 50), "base_params": {...}, ...}

* ``preprocessing = "image-relative-v1"`` or ``"-v2"``: the policy input is
  :func:`controllers.learning.policy_input.policy_matrix` over the batch (row b is
  :func:`~controllers.learning.policy_input.policy_vector` of sub-env b), the very functions of the
  training envs :class:`~controllers.learning.training_env.ServoPolicyEnv` and
  :class:`~controllers.learning.vector_training_env.VectorPolicyEnv`;
* ``"pixels-v1"``: the input is the pixel observation's image and desired image
  (:func:`~controllers.learning.policy_input.pixel_input`), for a CNN policy trained on a ``-v3`` id with
  ``observation="pixels"``; it runs on such an env only (the ``default-pixels`` suite);
* ``"none"`` (a plain SB3 zip without the member): the raw Dict observation is
  given to the model, whose algorithm is read from the zip's ``policy_class``;
* ``residual``: the policy output corrects planned-ibvs, as a bounded gain
  schedule of its feedback and feed-forward parts (``"gain"``) or a bounded
  twist added to its action (``"additive"``); see
  :func:`~controllers.learning.residual.compose_action`;
* ``action = "error-scaled"`` (policies acting alone): the output is scaled by the current
  goal error at every step (:mod:`controllers.learning.actions`); ``"twist"`` (default) uses it as is;
* ``decision_every``: the policy is queried every that many steps of an
  episode and its output held in between (the base law runs at every step),
  as in training.

Acting is deterministic (the Gaussian's mean), so a policy gives bit-identical
episodes for a seed. :func:`shipped_policies` lists the pretrained policies in
``controllers/policies/`` that the benchmark includes by name.
"""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np

from controllers.base import Agent
from controllers.learning.actions import ERROR_SCALE_PX, check_action, check_decision_every, check_error_scale, scale_action
from controllers.learning.policy_input import PREPROCESSING, PREPROCESSINGS, is_pixels, pixel_input, policy_matrix
from controllers.learning.residual import PlannerParts, action_size, base_inputs, check_bound, check_mode, compose_action
from vs_env._json import dumps_json

__all__ = ["LearnedAgent", "shipped_policies", "read_policy_meta", "write_policy_meta", "META_MEMBER", "POLICY_DIR"]

META_MEMBER = "vs_env_policy.json"
#: The shipped policies: controllers/policies/ (package data), beside this package.
POLICY_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "policies")
#: Benchmark name -> file in POLICY_DIR.
SHIPPED = {"ppo": "ppo.zip", "sac": "sac.zip", "residual-ppo": "residual_ppo.zip", "bc-dagger": "bc_dagger.zip"}
ALGOS = ("PPO", "SAC")


def shipped_policies() -> dict:
    """{benchmark name: absolute path} of the shipped pretrained policies that exist."""
    out = {}
    for name, fname in SHIPPED.items():
        path = os.path.join(POLICY_DIR, fname)
        if os.path.isfile(path):
            out[name] = path
    return out


def write_policy_meta(path: str, meta: dict) -> None:
    """Store ``meta`` as the zip member :data:`META_MEMBER` (replacing an older one)."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist() if n != META_MEMBER}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for n, data in members.items():
            z.writestr(n, data)
        z.writestr(META_MEMBER, dumps_json(meta, indent=2, sort_keys=True))


def read_policy_meta(path: str) -> dict:
    """The policy's description: the member :data:`META_MEMBER`, or one inferred from a plain SB3 zip."""
    if not os.path.isfile(path):
        raise ValueError(f"cannot read policy file {path!r}: no such file")
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if META_MEMBER in names:
                meta = _json_member(z, META_MEMBER, path)
            elif "data" in names:
                policy_class = _json_member(z, "data", path).get("policy_class", {})
                module = str(policy_class.get("__module__", "") if isinstance(policy_class, dict) else "")
                meta = {"algo": "SAC" if ".sac." in module else "PPO", "preprocessing": "none", "residual": None}
            else:
                raise ValueError(f"{path!r} is a zip but not a stable-baselines3 policy (no 'data' member)")
    except (zipfile.BadZipFile, EOFError):
        raise ValueError(f"{path!r} is not a stable-baselines3 policy zip") from None
    algo = str(meta.get("algo", "")).upper()
    if algo not in ALGOS:
        raise ValueError(f"policy {path!r} has algo {meta.get('algo')!r}; supported: {', '.join(ALGOS)}")
    prep = meta.get("preprocessing", "none")
    if prep not in (*PREPROCESSINGS, "none"):
        raise ValueError(f"policy {path!r} uses preprocessing {prep!r}; this build knows {', '.join(PREPROCESSINGS)} and 'none'")
    residual = meta.get("residual") or None
    meta = {**meta, "algo": algo, "preprocessing": prep, "residual": None if residual is None else check_mode(residual)}
    if meta["residual"]:
        if prep == "none":
            raise ValueError(f"policy {path!r}: a residual policy needs preprocessing {PREPROCESSING!r}")
        meta["residual_bound"] = check_bound(meta.get("residual_bound", float("nan")))
    meta["decision_every"] = check_decision_every(meta.get("decision_every", 1))
    meta["action"] = check_action(meta.get("action", "twist"))
    if meta["action"] != "twist" and (meta["residual"] or prep == "none"):
        raise ValueError(f"policy {path!r}: action {meta['action']!r} needs a policy acting alone on a vs_env preprocessing")
    if meta["action"] == "error-scaled":  # files written before the scale was a setting used ERROR_SCALE_PX
        meta["error_scale_px"] = check_error_scale(meta.get("error_scale_px", ERROR_SCALE_PX))
    return meta


def _json_member(z: zipfile.ZipFile, member: str, path: str) -> dict:
    """The zip member ``member`` as a JSON object; ValueError naming the file and the member otherwise."""
    try:
        doc = json.loads(z.read(member).decode("utf-8"))
    except (ValueError, zipfile.BadZipFile, OSError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ValueError(f"policy file {path!r}: its member {member!r} is not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"policy file {path!r}: its member {member!r} must be a JSON object, "
                         f"got {type(doc).__name__}")
    return doc


class LearnedAgent(Agent):
    """An SB3 policy file as an agent; residual policies add their output to planned-ibvs.

    Parameters
    ----------
    path : str
        The policy zip (``vs-train`` output or a shipped policy).
    device : str, default "cpu"
    camera, d_star_hat : optional overrides of the reset info's assumed values
        (as for every agent; the image size of the assumed camera scales the input).
    """

    name = "learned"

    def __init__(self, path, *, device: str = "cpu", camera=None, d_star_hat=None):
        super().__init__(camera=camera, d_star_hat=d_star_hat)
        self.path = os.path.abspath(os.fspath(path))
        self.meta = read_policy_meta(self.path)
        from stable_baselines3 import PPO, SAC

        cls = {"PPO": PPO, "SAC": SAC}[self.meta["algo"]]
        try:
            self.model = cls.load(self.path, device=device)
        except Exception as exc:  # SB3 raises assorted errors for a foreign or corrupt zip
            raise ValueError(f"cannot load {self.meta['algo']} policy {self.path!r}: {exc}") from None
        if self.meta["preprocessing"] != "none":
            want = action_size(self.meta["residual"])
            got = tuple(getattr(self.model.action_space, "shape", ()) or ())
            if got != (want,):
                raise ValueError(f"policy {self.path!r} outputs shape {got}, but residual mode {self.meta['residual']!r} "
                                 f"needs ({want},): the file was written by another version of vs-train")
        self.residual = self.meta["residual"]
        self.residual_bound = self.meta.get("residual_bound", 1.0)
        self._parts = PlannerParts(self.meta.get("base_params", {})) if self.residual else None
        self._geometry = None  # (B, 3): each sub-env's assumed image width, height and plan duration
        self._held = None  # (B, k): each sub-env's held policy output

    # -- acting: the whole batch at once -----------------------------------------------

    def _act_batch(self, obs: dict) -> np.ndarray:
        """(B, 6) actions: one batched base law, one batched input and one ``model.predict`` per step.

        The same base twists, input and hold as the training envs: the planned-ibvs parts at every
        step (:meth:`PlannerParts.stacked_twists`), :func:`policy_matrix` and the policy for the
        sub-envs whose decision is due (every ``decision_every`` acts of their episode, counted in
        the context stack), the held outputs in between. A single env is the batch of one.
        """
        stack = self._context_stack()
        if not stack.all_ready:
            raise ValueError("the agent has no episode context: call reset(observation, info) first, "
                             "or attach(vec_env) before predict")
        B = len(stack)
        if self.meta["preprocessing"] == "none":  # a plain SB3 zip: the raw Dict observation, every step
            raw = {k: np.asarray(v, np.float32) for k, v in obs.items()}
            a = np.asarray(self.model.predict(raw, deterministic=True)[0], np.float32).reshape(B, -1)
            stack.steps += 1
            return np.clip(a, -1.0, 1.0)
        T_ff, T_fb = self._parts.stacked_twists(stack, obs) if self._parts is not None else (None, None)
        due = stack.steps % self.meta["decision_every"] == 0  # a restarted sub-env's counter is 0: it decides
        if due.any():
            rows = slice(None) if due.all() else np.flatnonzero(due)
            sel = obs if due.all() else {k: v[rows] for k, v in obs.items()}
            extra = None if self._parts is None else base_inputs(T_ff[rows], T_fb[rows], stack.action_scale[rows])
            if is_pixels(self.meta["preprocessing"]):
                X = pixel_input(sel)
            else:
                W, H, T = self._geometry[rows].T
                X = policy_matrix(sel, W, H, T, extra, self.meta["preprocessing"])
            self._check_input(X, obs)
            self._held[rows] = np.asarray(self.model.predict(X, deterministic=True)[0], np.float64).reshape(len(X), -1)
        a = compose_action(self._held, self.residual_bound, self.residual, T_ff, T_fb, action_scale=stack.action_scale)
        if self.meta["action"] == "error-scaled":  # the gain follows the current goal error, as in training
            a = scale_action(a, obs["features"], obs["desired"], self.meta["error_scale_px"])
        stack.steps += 1
        return a

    def _check_input(self, X: np.ndarray, obs: dict) -> None:
        want = getattr(self.model.observation_space, "shape", None)
        if want is not None and tuple(X.shape[1:]) != tuple(want):
            n = np.asarray(obs["features"]).shape[-1] // 2
            raise ValueError(
                f"policy {os.path.basename(self.path)!r} was trained on another observation layout "
                f"(input {tuple(want)}, here {tuple(X.shape[1:])} for {n} points): use it on a target like its training one"
            )

    # -- episode contexts: each sub-env's image size and plan duration, kept as rows -------

    @staticmethod
    def _geometry_of(ctx) -> tuple[float, float, float]:
        cam = ctx.camera
        W, H = (np.nan, np.nan) if cam is None else (float(cam.width), float(cam.height))
        return W, H, float(ctx.memory.get("plan_duration", 4.0))

    def _ensure_contexts(self, n: int) -> None:
        fresh = len(self._contexts) != n or getattr(self, "_geometry", None) is None
        super()._ensure_contexts(n)
        if fresh or len(self._geometry) != n:
            self._geometry = np.array([self._geometry_of(c) for c in self._contexts], dtype=np.float64).reshape(n, 3)
            self._held = np.zeros((n, int(np.prod(self.model.action_space.shape))))

    def _set_context(self, i: int, ctx) -> None:
        super()._set_context(i, ctx)
        self._geometry[i] = self._geometry_of(ctx)

    def _context_from_info(self, info: dict):
        ctx = super()._context_from_info(info)
        ctx.memory["plan_duration"] = float(info.get("plan_duration", 4.0))
        return ctx

    def _restart(self, ctx):
        new = super()._restart(ctx)  # a fresh memory: the held output "r" is dropped
        new.memory["plan_duration"] = ctx.memory.get("plan_duration", 4.0)
        return new
