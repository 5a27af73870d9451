"""``vs-train``: train a PPO or SAC policy (stable-baselines3) on a vs_env id.

    vs-train --env vs_env/FreeCamera-v0 --algo ppo --residual gain --steps 300000 --n-envs 2 --seed 0 --out out/train

The learner sees :class:`controllers.learning.training_env.ServoPolicyEnv` (image-relative
observation vector; with ``--residual`` the action is planned-ibvs plus a bounded
residual); by default the training scenarios are drawn by
:class:`~vs_env.envs.randomizer.ScenarioRandomizer` (large rotations, rolls,
wrong K-hat and d-hat*, noise), ``--no-randomize`` keeps the env's own sampler.

``--steps`` counts env steps; the policy decides every ``--decision-every`` of them (default
10, i.e. 10 Hz) and its output is held in between. ``--time-budget MIN`` stops earlier on
wall time; the steps reached are recorded.

Every ``--eval-every`` steps the current policy is saved under ``OUT/checkpoints/``
and run by the benchmark runner (serial backend) on the suite of the training env's camera
(:func:`eval_target`: ``default`` for the free camera, ``arm`` for the eye-in-hand arm, run on
the training id); ``OUT/eval.csv`` gets one row per evaluation (success rate,
final and tracking errors). At the end ``OUT/policy.zip`` (with its description
member, see :mod:`controllers.learning.agent`), ``OUT/train_meta.json`` (exact command,
seed, package versions, wall time, last evaluation) and ``OUT/learning_curve.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import sys
import time
from functools import partial

import numpy as np

from benchmarks.out_paths import check_writable_folder
from benchmarks.train_record import git_state, plot_curve, uptime, versions

__all__ = ["main", "make_env", "evaluate_policy_file", "eval_target", "EVAL_COLUMNS"]

EVAL_COLUMNS = ("steps", "wall_s", "train_wall_s", "episodes", "success_rate", "final_error_px_median", "final_error_px_mean",
                "mean_tracking_error_px_median", "max_tracking_error_px_median")
ALGOS = ("ppo", "sac", "bc")
V1 = "vs_env/FreeCamera-v1"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="vs-train", description="Train a stable-baselines3 policy on a vs_env id.")
    ap.add_argument("--env", default=V1, help=f"env id (default: {V1})")
    ap.add_argument("--algo", default="ppo",
                    help="ppo | sac | bc (behaviour cloning of planned-ibvs then DAgger rounds; needs --vector) (default: ppo)")
    ap.add_argument("--dagger-rounds", type=int, default=6, help="bc: DAgger rounds after the cloning round (default: 6)")
    ap.add_argument("--bc-decisions", type=int, default=300,
                    help="bc: vector steps (decisions of every sub-env) collected per round (default: 300)")
    ap.add_argument("--bc-epochs", type=int, default=10, help="bc: passes over the aggregated data per round (default: 10)")
    ap.add_argument("--init", default=None, metavar="POLICY",
                    help="ppo: start from this PPO policy zip (e.g. a bc policy) instead of random weights")
    ap.add_argument("--reward", default=None,
                    help="tracking | goal | progress (default: the env id's own: progress for -v1, tracking for -v0)")
    ap.add_argument("--steps", type=int, default=200_000,
                    help="total environment steps (default: 200000); the policy decides every --decision-every of them")
    ap.add_argument("--n-envs", type=int, default=2, help="parallel envs; > 1 uses SubprocVecEnv (default: 2)")
    ap.add_argument("--vector", type=int, default=0, metavar="N",
                    help="train on N sub-envs of the native vector env in this process (VectorPolicyEnv) "
                         "instead of --n-envs single envs (vs_env.VECTOR_ENV_IDS: the free camera, every -v2 id)")
    ap.add_argument("--action", default=None,
                    help="twist | error-scaled: a policy acting alone outputs the normalised twist, or a twist scaled "
                         "by the goal error (default: error-scaled; a residual policy composes on planned-ibvs)")
    ap.add_argument("--preprocessing", default=None,
                    help="image-relative-v1 | image-relative-v2 (default: v2, which adds the goal direction and size) | "
                         "pixels-v1 (the image and desired image of a -v3 free camera's pixel observation, a CNN policy)")
    ap.add_argument("--cnn", default="small", help="pixels-v1: small | nature, the image encoder (default: small)")
    ap.add_argument("--n-epochs", type=int, default=5, help="PPO: passes over each rollout (default: 5)")
    ap.add_argument("--batch-size", type=int, default=256, help="minibatch size (default: 256)")
    ap.add_argument("--shaping", default="none",
                    help="none | log: add k (phi(s') - phi(s)), phi = -ln(goal error + 0.1 px), to each decision's reward")
    ap.add_argument("--shaping-scale", type=float, default=1.0, help="k of --shaping log (default: 1)")
    ap.add_argument("--error-scale-px", type=float, default=None,
                    help="error-scaled action: the goal error (RMS px) from which the full range is available; larger "
                         "gives finer output resolution near the goal (default: 50)")
    ap.add_argument("--curriculum", type=float, default=None, metavar="START_PX",
                    help="--vector: success-tolerance curriculum from START_PX down to the env's own tolerance, shrunk "
                         "by --curriculum-factor whenever the last --curriculum-window episodes succeed at "
                         "--curriculum-rate (the env id is unchanged)")
    ap.add_argument("--curriculum-rate", type=float, default=0.5, help="curriculum: success rate that shrinks the tolerance (default: 0.5)")
    ap.add_argument("--curriculum-factor", type=float, default=0.7, help="curriculum: shrink factor (default: 0.7)")
    ap.add_argument("--curriculum-window", type=int, default=256, help="curriculum: episodes per rate (default: 256)")
    ap.add_argument("--gradient-steps", type=int, default=1,
                    help="SAC: gradient steps per vector step (default: 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", default=None, metavar="S0,S1,...",
                    help="one run per seed, one after another, into OUT_s<seed>/ each (the same budget each)")
    ap.add_argument("--out", default="out/train", help="output folder (default: out/train)")
    ap.add_argument("--residual", nargs="?", const="gain", default=None, metavar="MODE",
                    help="learn a bounded residual on top of planned-ibvs: gain (default) | additive")
    ap.add_argument("--residual-bound", type=float, default=None,
                    help="gain: largest |log2| of the gain factors (default 2); additive: normalised twist (default 0.3)")
    ap.add_argument("--decision-every", type=int, default=10,
                    help="env steps per policy decision, the output held in between (default: 10, i.e. 10 Hz)")
    ap.add_argument("--gamma", type=float, default=0.99, help="discount per decision (default: 0.99)")
    ap.add_argument("--no-randomize", action="store_true", help="train on the env's own scenario sampler")
    ap.add_argument("--max-rotation", type=float, default=180.0, help="largest training rotation, deg (default: 180)")
    ap.add_argument("--net-arch", default="64,64", help="hidden layer sizes (default: 64,64)")
    ap.add_argument("--lr", type=float, default=3e-4, help="learning rate (default: 3e-4)")
    ap.add_argument("--n-steps", type=int, default=512, help="PPO rollout length per env, in decisions (default: 512)")
    ap.add_argument("--log-std-init", type=float, default=None,
                    help="initial log std of the Gaussian (default: -1 residual, -0.5 otherwise; with --init: "
                         "replaces the loaded policy's, default: kept)")
    ap.add_argument("--time-budget", type=float, default=None,
                    help="stop after this many minutes of training wall time, evaluations excluded (the steps reached are recorded)")
    ap.add_argument("--eval-every", type=int, default=0, help="evaluate every N steps on the env's suite: default, or arm for the arm (0: at the end)")
    ap.add_argument("--patience", type=int, default=0, metavar="P",
                    help="stop after P evaluations in a row without a better one (bc: per DAgger round with --eval-every 1) (default: 0, never)")
    ap.add_argument("--keep-best", action="store_true",
                    help="OUT/policy.zip is the best evaluated checkpoint (more successes, then smaller median final error); "
                         "the last weights go to OUT/last_policy.zip")
    ap.add_argument("--eval-episodes", type=int, default=20, help="suite episodes per evaluation (default: 20)")
    ap.add_argument("--eval-backend", default="serial",
                    help="serial | vector: the benchmark runner's backend for the evaluations (default: serial)")
    ap.add_argument("--env-kwargs", default="{}", help="JSON dict of extra env kwargs")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def make_env(env_id: str, env_kwargs: dict, residual: str | None, residual_bound: float, randomize: dict | None,
             decision_every: int = 1, preprocessing: str = "image-relative-v1", action: str = "twist",
             shaping: str = "none", shaping_scale: float = 1.0, error_scale_px: float = 50.0):
    """The training env: gymnasium.make(env_id) [-> ScenarioRandomizer] -> ServoPolicyEnv."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids in a SubprocVecEnv worker)
    from controllers.learning.training_env import ServoPolicyEnv
    from vs_env.envs.randomizer import ScenarioRandomizer

    env = gym.make(env_id, **env_kwargs)
    if randomize is not None:
        env = ScenarioRandomizer(env, **randomize)
    return ServoPolicyEnv(env, residual=residual, residual_bound=residual_bound, decision_every=decision_every,
                          preprocessing=preprocessing, action=action, shaping=shaping, shaping_scale=shaping_scale,
                          error_scale_px=error_scale_px)


def eval_target(env_id: str, preprocessing: str | None = None) -> tuple[str, str | None]:
    """``(suite, env override)`` evaluating a policy trained on ``env_id``: the free camera runs ``default`` on the
    suite's own id, as every free-camera result so far; an arm runs its camera's newest suite (``arm``, ``omni``) on
    the training id (e.g. ``arm@v2``, made on ``EyeInHand-v1``'s PyBullet arm, on the ``-v2`` numpy arm trained on)."""
    family = env_id.split("/")[-1].rsplit("-v", 1)[0]
    if preprocessing == "pixels-v1":  # default's episodes with the pixel observation (a -v3 free camera)
        return "default-pixels", None
    return {"FreeCamera": ("default", None), "EyeInHand": ("arm", env_id), "OmniEyeInHand": ("omni", env_id)}[family]


def evaluate_policy_file(path: str, out_dir: str, episodes: int, name: str = "policy", backend: str = "serial", env_id: str = V1) -> dict:
    """Run a policy file on the first ``episodes`` episodes of ``env_id``'s suite (:func:`eval_target`) -> summary row.

    ``backend="vector"`` runs them as one batch (the agent acts on it at once); the outcomes equal
    the serial runner's to rounding (tests/test_benchmark.py)."""
    from benchmarks.run.agents import ControllerSpec
    from benchmarks.run.runner import run_benchmark
    from benchmarks.run.suites import get_suite

    from controllers.learning.agent import read_policy_meta

    suite, env = eval_target(env_id, read_policy_meta(path)["preprocessing"])
    rows = run_benchmark(get_suite(suite), [ControllerSpec(name, "policy", {}, os.path.abspath(path))], out_dir, episodes, 0, backend, env_id=env, progress=False)
    f = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    succ = np.array([r["success"] == "true" for r in rows])
    return {
        "episodes": len(rows),
        "success_rate": float(succ.mean()),
        "final_error_px_median": float(np.nanmedian(f("final_error_px"))),
        "final_error_px_mean": float(np.nanmean(f("final_error_px"))),
        "mean_tracking_error_px_median": float(np.nanmedian(f("mean_tracking_error_px"))),
        "max_tracking_error_px_median": float(np.nanmedian(f("max_tracking_error_px"))),
    }


def _check(a):
    import gymnasium as gym

    import vs_env

    if a.env not in gym.registry or not a.env.startswith("vs_env/"):
        raise ValueError(f"unknown env {a.env!r}; valid choices: {', '.join(vs_env.ENV_IDS)}")
    a.algo = a.algo.lower()
    if a.algo not in ALGOS:
        raise ValueError(f"unknown algo {a.algo!r}; valid choices: {', '.join(ALGOS)}")
    if a.reward not in (None, "tracking", "goal", "progress"):
        raise ValueError(f"unknown reward {a.reward!r}; valid choices: tracking, goal, progress")
    for name in ("steps", "n_envs", "eval_episodes", "n_steps", "batch_size", "gradient_steps", "bc_decisions", "bc_epochs",
                 "n_epochs"):
        if getattr(a, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.time_budget is not None and not (math.isfinite(a.time_budget) and a.time_budget > 0):
        raise ValueError(f"--time-budget must be a positive number of minutes, got {a.time_budget}")
    if a.eval_backend not in ("serial", "vector"):
        raise ValueError(f"unknown --eval-backend {a.eval_backend!r}; valid choices: serial, vector")
    if a.eval_every < 0 or a.patience < 0:
        raise ValueError(f"--eval-every and --patience must be >= 0, got {a.eval_every} and {a.patience}")
    if (a.patience or a.keep_best) and not a.eval_every:
        raise ValueError("--patience and --keep-best need --eval-every (they act on the evaluations)")
    try:
        arch = [int(x) for x in a.net_arch.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--net-arch takes comma-separated layer sizes like 64,64, got {a.net_arch!r}") from None
    if not arch or min(arch) < 1:
        raise ValueError(f"--net-arch takes positive layer sizes like 64,64, got {a.net_arch!r}")
    try:
        kw = json.loads(a.env_kwargs)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--env-kwargs must be a JSON object: {exc}") from None
    if not isinstance(kw, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {a.env_kwargs!r}")
    if not (math.isfinite(a.lr) and a.lr > 0):
        raise ValueError(f"--lr must be a positive number, got {a.lr}")
    from controllers.learning.actions import ERROR_SCALE_PX, check_action, check_decision_every, check_error_scale
    from controllers.learning.policy_input import LATEST, check_preprocessing
    from controllers.learning.residual import check_bound, check_mode
    from controllers.learning.shaping import check_shaping

    if a.residual is not None:
        check_mode(a.residual)
    if a.residual_bound is None:
        a.residual_bound = 0.3 if a.residual == "additive" else 2.0
    check_bound(a.residual_bound)
    check_decision_every(a.decision_every)
    a.preprocessing = check_preprocessing(a.preprocessing or LATEST)
    check_shaping(a.shaping)
    if not (math.isfinite(a.shaping_scale) and a.shaping_scale > 0):
        raise ValueError(f"--shaping-scale must be a positive number, got {a.shaping_scale}")
    if a.action is None:
        a.action = "twist" if a.residual else "error-scaled"
    check_action(a.action)
    if a.error_scale_px is not None and a.action != "error-scaled":
        raise ValueError("--error-scale-px is the scale of --action error-scaled")
    a.error_scale_px = check_error_scale(ERROR_SCALE_PX if a.error_scale_px is None else a.error_scale_px)
    if a.curriculum is not None:
        if not a.vector:
            raise ValueError("--curriculum runs in the vector training env: give --vector N")
        if a.algo == "bc":
            raise ValueError("--curriculum is for reinforcement learning; --algo bc imitates planned-ibvs")
    if a.residual and a.action != "twist":
        raise ValueError("--action error-scaled is for policies acting alone; a residual composes on planned-ibvs")
    if a.dagger_rounds < 0:
        raise ValueError(f"--dagger-rounds must be >= 0, got {a.dagger_rounds}")
    if a.algo == "bc" and not a.vector:
        raise ValueError("--algo bc runs on the native vector env: give --vector N")
    if a.algo == "bc" and a.residual:
        raise ValueError("--algo bc clones planned-ibvs itself; a residual's clone is its zero output")
    if a.init is not None:
        if a.algo != "ppo":
            raise ValueError("--init starts PPO from a policy zip; it is for --algo ppo")
        if not os.path.isfile(a.init):
            raise ValueError(f"--init {a.init!r}: no such file")
    if a.vector < 0:
        raise ValueError(f"--vector must be >= 0 sub-envs, got {a.vector}")
    if a.vector and a.env not in vs_env.VECTOR_ENV_IDS:
        raise ValueError(f"--vector needs an id with a native vector env ({', '.join(vs_env.VECTOR_ENV_IDS)}), got {a.env!r}")
    if not 0.0 < a.gamma <= 1.0:
        raise ValueError(f"--gamma must be in (0, 1], got {a.gamma}")
    env_kwargs = {**({"reward": a.reward} if a.reward else {}), **kw}
    if a.preprocessing == "pixels-v1":
        _check_pixels(a, env_kwargs)
    _check_env_kwargs(a.env, env_kwargs, a.env_kwargs)
    return arch, env_kwargs


def _check_pixels(a, env_kwargs: dict) -> None:
    """--preprocessing pixels-v1: PPO with a CNN, acting alone on a -v3 free camera's pixel observation."""
    from controllers.learning.pixel_cnn import CNNS

    if a.cnn not in CNNS:
        raise ValueError(f"unknown --cnn {a.cnn!r}; valid choices: {', '.join(CNNS)}")
    if a.algo != "ppo" or a.residual or a.curriculum is not None or "FreeCamera" not in a.env:
        raise ValueError("--preprocessing pixels-v1 trains PPO acting alone (no --residual, no --curriculum) on a "
                         "FreeCamera -v3 id")
    env_kwargs["observation"] = "pixels"


def _check_env_kwargs(env_id: str, env_kwargs: dict, given: str) -> None:
    """Build the env once here: a bad keyword fails in one line, not in every SubprocVecEnv worker."""
    import gymnasium as gym

    from benchmarks.run.suites import pinned_version

    try:
        with pinned_version():  # the id given is the one to train on: no notice that a newer one exists
            env = gym.make(env_id, **env_kwargs)
    except (TypeError, ValueError) as exc:
        # gymnasium appends the creator's kwargs to a TypeError; the user's own JSON says it better.
        msg = " ".join(str(exc).split()).split(" was raised from the environment creator")[0]
        raise ValueError(f"--env-kwargs {given} rejected by {env_id}: {msg}") from None
    env.close()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = _parser().parse_args(argv)
    try:
        if a.seeds is not None:
            return _train_seeds(a, argv)
        return _train(a, argv)
    except ValueError as exc:
        print(f"vs-train: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        raise SystemExit(2)


def _without(argv: list, options: tuple) -> list:
    """``argv`` without the given options and their values (``--opt V`` and ``--opt=V``)."""
    out, skip = [], False
    for x in argv:
        if skip:
            skip = False
        elif x in options:
            skip = True
        elif not any(x.startswith(o + "=") for o in options):
            out.append(x)
    return out


def _train_seeds(a, argv) -> int:
    """--seeds S0,S1,...: one run per seed, one after another, each into ``OUT_s<seed>/``.

    Each seed's run is exactly ``vs-train ... --seed S --out OUT_s<S>`` (that is the command its
    train_meta.json records, beside this driver's own), with the same budget, so the folders are
    what ``benchmarks.learning_report`` reads (``<algo>_s<seed>``).
    """
    try:
        seeds = [int(x) for x in a.seeds.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated integers like 0,1,2,3,4, got {a.seeds!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"--seeds takes distinct non-negative integers like 0,1,2,3,4, got {a.seeds!r}")
    base = _without(argv, ("--seeds", "--seed", "--out"))
    prefix = a.out.rstrip("/\\")
    for seed in seeds:  # every seed's folder before the first seed trains
        check_writable_folder(f"{prefix}_s{seed}", "--out folder")
    for seed in seeds:
        one = [*base, "--seed", str(seed), "--out", f"{prefix}_s{seed}"]
        print(f"vs-train --seeds: seed {seed} -> {prefix}_s{seed}", file=sys.stderr)
        _train(_parser().parse_args(one), one, driver="vs-train " + " ".join(shlex.quote(x) for x in argv))
    return 0


def _train(a, argv, driver: str | None = None) -> int:
    check_writable_folder(a.out, "--out folder")  # before the env is built and training starts
    arch, env_kwargs = _check(a)
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    from tqdm import tqdm

    from controllers.learning.agent import write_policy_meta
    from controllers.learning.imitation import BestScore
    from vs_env._json import dump_json
    # Two shared cores: one torch thread, the envs in their own processes.
    torch.set_num_threads(1)
    os.makedirs(a.out, exist_ok=True)
    randomize = None if a.no_randomize else {"max_rotation_deg": a.max_rotation}
    if a.vector:
        from controllers.learning.vector_training_env import VectorPolicyEnv

        vec = VectorPolicyEnv(a.env, a.vector, env_kwargs, a.residual, a.residual_bound, a.decision_every,
                              preprocessing=a.preprocessing, action=a.action, randomize=randomize, expert=a.algo == "bc",
                              shaping=a.shaping, shaping_scale=a.shaping_scale, error_scale_px=a.error_scale_px,
                              curriculum=None if a.curriculum is None else {
                                  "start_px": a.curriculum, "target_rate": a.curriculum_rate,
                                  "factor": a.curriculum_factor, "window": a.curriculum_window})
        a.n_envs = a.vector
    else:
        # A partial of a module-level function pickles into the SubprocVecEnv workers.
        factories = [partial(make_env, a.env, env_kwargs, a.residual, a.residual_bound, randomize, a.decision_every,
                             a.preprocessing, a.action, a.shaping, a.shaping_scale, a.error_scale_px)
                     for _ in range(a.n_envs)]
        vec = SubprocVecEnv(factories, start_method="spawn") if a.n_envs > 1 else DummyVecEnv(factories)
    vec.seed(a.seed)
    log_std = a.log_std_init if a.log_std_init is not None else (-1.0 if a.residual else -0.5)
    if a.init is not None:
        try:
            model = PPO.load(a.init, env=vec, device="cpu", seed=a.seed, learning_rate=a.lr, n_steps=a.n_steps,
                             batch_size=min(a.batch_size, a.n_steps * a.n_envs), gamma=a.gamma)
        except Exception as exc:  # SB3 raises assorted errors for a foreign zip or another observation layout
            raise ValueError(f"--init {a.init!r}: cannot continue it on this env: {exc}") from None
    elif a.algo in ("ppo", "bc"):  # bc fits the same actor-critic network, so PPO can fine-tune its output
        from controllers.learning.pixel_cnn import CNNS

        cnn = {} if a.preprocessing != "pixels-v1" else {"features_extractor_class": CNNS[a.cnn]}
        model = PPO("CnnPolicy" if cnn else "MlpPolicy", vec, learning_rate=a.lr, n_steps=a.n_steps,
                    batch_size=min(a.batch_size, a.n_steps * a.n_envs), n_epochs=a.n_epochs, gamma=a.gamma,
                    gae_lambda=0.95, policy_kwargs={"net_arch": arch, "log_std_init": log_std, **cnn}, seed=a.seed,
                    device="cpu", verbose=0)
    else:
        model = SAC("MlpPolicy", vec, learning_rate=a.lr, buffer_size=500_000, learning_starts=1000, batch_size=a.batch_size,
                    gradient_steps=a.gradient_steps,
                    gamma=a.gamma, policy_kwargs={"net_arch": arch, "log_std_init": log_std}, seed=a.seed, device="cpu",
                    verbose=0)
    if a.init is not None:
        arch = list(getattr(model.policy, "net_arch", arch))  # the loaded network's layers, not --net-arch's
        if a.log_std_init is not None:  # e.g. a bc policy's std is its untrained initial one: set the exploration
            with torch.no_grad():
                model.policy.log_std.fill_(a.log_std_init)
    meta = {
        "algo": "PPO" if a.algo == "bc" else a.algo.upper(), "trained_by": a.algo, "preprocessing": a.preprocessing, "action": a.action, "residual": a.residual,
        "residual_bound": float(a.residual_bound), "decision_every": a.decision_every, "base_params": {}, "env_id": a.env, "reward": a.reward,
        "seed": a.seed, "net_arch": arch, "error_scale_px": a.error_scale_px,
        **({"cnn": a.cnn} if a.preprocessing == "pixels-v1" else {}),
    }
    eval_csv = os.path.join(a.out, "eval.csv")
    up_start = uptime()
    git = git_state()  # before training: the code that trains, even if the tree changes meanwhile
    load_start = os.getloadavg()  # uptime's 1, 5 and 15 min load averages
    best = BestScore(a.patience)
    t_start = time.perf_counter()
    eval_wall = [0.0]
    history = []
    stopped = [None]  # what ended training: "time_budget", else the step count or the DAgger rounds

    def evaluate(steps: int, rank: bool = True):
        t0 = time.perf_counter()
        ck = os.path.join(a.out, "checkpoints", f"step_{steps:09d}.zip")
        os.makedirs(os.path.dirname(ck), exist_ok=True)
        model.save(ck)
        write_policy_meta(ck, {**meta, "steps": steps})
        res = evaluate_policy_file(ck, os.path.join(a.out, "eval", f"step_{steps:09d}"), a.eval_episodes,
                                   backend=a.eval_backend, env_id=a.env)
        wall = t0 - t_start  # when the evaluation started: the curve's time axis leaves this evaluation out
        row = {"steps": steps, "wall_s": round(wall, 2), "train_wall_s": round(wall - eval_wall[0], 2), **res}
        history.append(row)
        if rank and best.update(row):
            best.best["checkpoint"] = ck
        new = not os.path.exists(eval_csv)
        with open(eval_csv, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
            if new:
                w.writeheader()
            w.writerow(row)
        eval_wall[0] += time.perf_counter() - t0
        return row

    class Progress(BaseCallback):
        """tqdm bar in env steps, evaluations every --eval-every env steps, the step and time budgets."""

        def __init__(self):
            super().__init__()
            self.bar = None
            self.env_steps = 0
            self.next_eval = a.eval_every if a.eval_every else None

        def _on_training_start(self):
            self.bar = tqdm(total=a.steps, desc="vs-train", unit="step", disable=a.quiet)

        def _on_step(self):
            n = sum(int(i.get("env_steps", 1)) for i in self.locals["infos"])
            self.env_steps += n
            self.bar.update(n)
            if self.next_eval is not None and self.env_steps >= self.next_eval:
                row = evaluate(self.env_steps)
                self.bar.set_postfix(success=f"{row['success_rate']:.2f}", err=f"{row['final_error_px_median']:.2g}")
                while self.next_eval <= self.env_steps:
                    self.next_eval += a.eval_every
                if best.exhausted:
                    stopped[0] = "patience"
                    return False
            if self.env_steps >= a.steps:
                return False
            if a.time_budget is not None and time.perf_counter() - t_start - eval_wall[0] > 60.0 * a.time_budget:
                stopped[0] = "time_budget"
                return False  # the training wall-time budget (evaluations excluded) is spent: stop with the steps reached
            return True

        def _on_training_end(self):
            self.bar.close()

    if os.path.exists(eval_csv):
        os.remove(eval_csv)
    if a.eval_every:  # bc's untrained weights are no candidate: its best and patience start with round 0
        evaluate(0, rank=a.algo != "bc")
    if a.algo == "bc":
        env_steps = _imitate(a, model, vec, evaluate, t_start, eval_wall, stopped, best)
    else:
        progress = Progress()
        # Decisions never outnumber env steps: the callback stops at --steps env steps.
        model.learn(total_timesteps=a.steps, callback=progress, reset_num_timesteps=a.init is None)
        env_steps = progress.env_steps
    train_wall = time.perf_counter() - t_start
    vec.close()
    policy = os.path.join(a.out, "policy.zip")
    model.save(policy)
    write_policy_meta(policy, {**meta, "steps": env_steps, "decisions": int(model.num_timesteps)})
    final = history[-1] if history and history[-1]["steps"] == env_steps else evaluate(env_steps)
    if a.keep_best:  # the best evaluated checkpoint is the run's policy; the last weights stay beside it
        import shutil

        os.replace(policy, os.path.join(a.out, "last_policy.zip"))
        shutil.copyfile(best.best["checkpoint"], policy)
    doc = {
        "command": "vs-train " + " ".join(shlex.quote(x) for x in argv),
        "driver_command": driver,
        "git_commit": git["commit"],
        "git_dirty": git["dirty"],
        "seed": a.seed,
        "algo": a.algo.upper(),
        "init": a.init,
        "dagger": None if a.algo != "bc" else {"rounds": a.dagger_rounds, "decisions": a.bc_decisions, "epochs": a.bc_epochs},
        "env_id": a.env,
        "env_kwargs": env_kwargs,
        "residual": a.residual,
        "residual_bound": a.residual_bound,
        "decision_every": a.decision_every,
        "gamma": a.gamma,
        "randomize": randomize,
        "net_arch": arch,
        "steps": env_steps,
        "decisions": int(model.num_timesteps),
        "n_envs": a.n_envs,
        "vector": bool(a.vector),
        "preprocessing": a.preprocessing,
        "cnn": a.cnn if a.preprocessing == "pixels-v1" else None,
        "n_epochs": a.n_epochs,
        "action": a.action,
        "time_budget_min": a.time_budget,
        "budget": {"env_steps": a.steps, "train_minutes": a.time_budget},
        "env_steps": env_steps,
        "stopped_by": stopped[0] or ("dagger_rounds" if a.algo == "bc" else "env_steps"),
        "load_average_1min": {"start": round(load_start[0], 2), "end": round(os.getloadavg()[0], 2)},
        "uptime": {"start": up_start, "end": uptime()},
        "load_average_1_5_15min": {"start": [round(x, 2) for x in load_start], "end": [round(x, 2) for x in os.getloadavg()]},
        "shaping": a.shaping,
        "shaping_scale": a.shaping_scale,
        "error_scale_px": a.error_scale_px,
        "curriculum": None if getattr(vec, "curriculum", None) is None else {
            "start_px": a.curriculum, "target_rate": a.curriculum_rate, "factor": a.curriculum_factor,
            "window": a.curriculum_window, "final_tolerance_px": vec.curriculum.tolerance,
            "episodes": vec.curriculum.episodes,
            "history": [{"episodes": n, "tolerance_px": t} for n, t in vec.curriculum.history]},
        "wall_time_s": round(train_wall, 1),
        "eval_wall_time_s": round(eval_wall[0], 1),
        "eval_backend": a.eval_backend,
        "eval_suite": dict(zip(("suite", "env_id"), eval_target(a.env, a.preprocessing))),
        "cpu_count": os.cpu_count(),
        "versions": versions(),
        "final_eval": final,
        "best_eval": None if best.best is None else {k: v for k, v in best.best.items() if k != "checkpoint"},
        "patience": a.patience,
        "policy": os.path.basename(policy),
        "policy_is": "best" if a.keep_best else "last",
        "policy_bytes": os.path.getsize(policy),
    }
    with open(os.path.join(a.out, "train_meta.json"), "w") as f:
        dump_json(doc, f, indent=2)
    if len(history) > 1:
        plot_curve(history, os.path.join(a.out, "learning_curve.png"), doc["command"], eval_target(a.env, a.preprocessing)[0])
    print(f"policy {policy} ({doc['policy_bytes'] / 1e3:.0f} kB), {doc['steps']} steps in {train_wall:.0f} s; "
          f"{eval_target(a.env, a.preprocessing)[0]} suite ({final['episodes']} episodes): success {final['success_rate']:.0%}, "
          f"final error median {final['final_error_px_median']:.3g} px")
    return 0


def _imitate(a, model, vec, evaluate, t_start, eval_wall, stopped, best) -> int:
    """--algo bc: behaviour cloning of planned-ibvs and DAgger rounds (:func:`controllers.learning.imitation.dagger`)."""
    from controllers.learning.imitation import dagger

    next_eval = [a.eval_every]

    def on_round(rec):
        # Evaluated every --eval-every env steps (every round when it is 1), as the RL algorithms.
        line = f"bc round {rec['round']}: {rec['samples']} samples, loss {rec['loss']:.4g}"
        if a.eval_every and rec["env_steps"] >= next_eval[0]:
            row = evaluate(rec["env_steps"])
            line += f", default success {row['success_rate']:.0%}"
            while next_eval[0] <= rec["env_steps"]:
                next_eval[0] += a.eval_every
        print(line, file=sys.stderr)

    def stop():
        if best.exhausted:
            stopped[0] = "patience"
        if a.time_budget is not None and time.perf_counter() - t_start - eval_wall[0] > 60.0 * a.time_budget:
            stopped[0] = "time_budget"
        return stopped[0] is not None

    hist = dagger(model, vec, a.dagger_rounds, a.bc_decisions, epochs=a.bc_epochs, batch_size=a.batch_size, lr=a.lr,
                  seed=a.seed, on_round=on_round, stop=stop)
    return hist[-1]["env_steps"]


if __name__ == "__main__":  # python -m benchmarks.train ... runs vs-train from this checkout
    raise SystemExit(main())
