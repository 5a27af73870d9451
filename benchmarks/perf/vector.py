"""Speed of the native vector env, beside the single env in the same run.

``python -m benchmarks.perf.vector [--quick]`` prints (and ``perf_vector()`` returns):

* ``single_env``: the id (default ``FreeCamera-v2``) through ``gymnasium.make``, zero actions, resets included;
  and the same loop with ``planned-ibvs`` acting;
* ``vector_env``: ``make_vec(..., vectorization_mode="vector_entry_point")`` at B = 1,024, zero
  actions for more than one episode length, so that every sub-env auto-resets at least once
  (resets included); and the same with ``planned-ibvs`` acting on the whole batch (``act_ms``: one ``act()`` on
  the batch; ``act_share``: its part of the loop's time);
* ``reset_ms_per_env``: a batched reset of B sub-envs over B, against one single-env reset;
* ``sb3_ppo``: PPO ``MultiInputPolicy`` env steps per second (collection and updates) on
  ``make_sb3_vec_env`` with 64 and 256 sub-envs, against SB3's ``SubprocVecEnv`` of 8 single envs;
* ``memory_mb_B4096``: peak RSS of a process that builds B = 4,096 sub-envs and steps them.

``--act ID`` times ``planned-ibvs``'s ``act()`` alone on a batch of 1,024 sub-envs of ID (:func:`act_time`),
``--reset ID`` a batched reset of 1,024 (:func:`reset_time`), ``--single-pair ID1 ID2`` two single envs alternated
in one process (:func:`single_pair`); run as a script (``python benchmarks/perf/vector.py
--act ID``) they time whichever checkout ``PYTHONPATH`` names, for a before/after in one run.
``--env ID`` times another id with a native vector env (default ``vs_env/FreeCamera-v2``; ``-v1`` is the
same env in results; the arms: ``vs_env/EyeInHand-v2``, ``vs_env/OmniEyeInHand-v2``); ``--no-ppo`` skips the SB3
figures and the memory probe (the env figures alone); ``--also-single ID`` times one more single env in the same
run (``single_env["also"]``: e.g. ``vs_env/EyeInHand-v1``, PyBullet's arm, beside the -v2 arm's numpy model).

Speed is reported, never asserted: these machines are shared, so quote the ratios.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time

import numpy as np

from vs_env._json import dumps_json

__all__ = ["perf_vector", "act_time", "reset_time", "single_pair"]

ENV_ID = "vs_env/FreeCamera-v2"


def _single(agent_name: str | None, n_steps: int, env_id: str | None = None) -> float:
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)
    from controllers import make_controller

    env = gym.make(env_id or ENV_ID)
    obs, info = env.reset(seed=0)
    agent = make_controller(agent_name) if agent_name else None
    if agent:
        agent.reset(obs, info)
    zero = np.zeros(6, np.float32)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, te, tr, info = env.step(agent.act(obs) if agent else zero)
        if te or tr:
            obs, info = env.reset()
            if agent:
                agent.reset(obs, info)
    return n_steps / (time.perf_counter() - t0)


def single_pair(env_ids, rounds: int = 120, chunk: int = 100) -> dict:
    """Two (or more) single envs in one process, :func:`_single`'s loop (zero actions, resets included), alternated
    in chunks of ``chunk`` steps (the order flipped every round): ``{id: steps/s}`` of the median chunk of each, and
    the ratios to the first id. On a loaded machine the median chunk is what one env costs between pre-emptions."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)

    envs = {i: gym.make(i) for i in env_ids}
    zero = np.zeros(6, np.float32)

    def run(env, n):
        t0 = time.perf_counter()
        for _ in range(n):
            _, _, te, tr, _ = env.step(zero)
            if te or tr:
                env.reset()
        return time.perf_counter() - t0

    for env in envs.values():
        env.reset(seed=0)
        run(env, 200)  # warm-up
    times = {i: [] for i in env_ids}
    for r in range(rounds):
        for i in env_ids if r % 2 == 0 else env_ids[::-1]:
            times[i].append(run(envs[i], chunk))
    sps = {i: chunk / float(np.median(times[i])) for i in env_ids}
    return {"steps_per_s": sps, "ratio_to_first": {i: sps[i] / sps[env_ids[0]] for i in env_ids}}


def _vector(B: int, agent_name: str | None, n_steps: int) -> dict:
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)
    from controllers import make_controller

    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")
    t0 = time.perf_counter()
    obs, info = venv.reset(seed=0)
    reset_s = time.perf_counter() - t0
    agent = make_controller(agent_name) if agent_name else None
    if agent:
        agent.reset(obs, info)
    zero = np.zeros((B, 6), np.float32)
    ends, act_s = 0, 0.0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        if agent:
            t_act = time.perf_counter()
            action = agent.act(obs)
            act_s += time.perf_counter() - t_act
        obs, _, te, tr, info = venv.step(action if agent else zero)
        ends += int((te | tr).sum())
        if agent and "assumed_camera" in info:
            agent.reset(obs, info)
    dt = time.perf_counter() - t0
    out = {"steps_per_s": B * n_steps / dt, "episode_ends": ends, "reset_ms_per_env": 1e3 * reset_s / B, "B": B,
           "steps": n_steps}
    if agent:
        out["act_share"] = act_s / dt  # the agent's part of the loop's time
        out["act_ms"] = 1e3 * act_s / n_steps  # one act() on the whole batch
    return out


def act_time(env_id: str, B: int = 1024, n_steps: int = 30, agent_name: str = "planned-ibvs") -> dict:
    """The median time of one ``act()`` of ``agent_name`` on a batch of B sub-envs of ``env_id`` over ``n_steps``
    steps of its own actions (``--act ID``): the agent alone, without the env's step."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)
    from controllers import make_controller

    venv = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point")
    obs, info = venv.reset(seed=0)
    agent = make_controller(agent_name)
    agent.reset(obs, info)
    times = []
    for _ in range(n_steps):
        t0 = time.perf_counter()
        action = agent.act(obs)
        times.append(time.perf_counter() - t0)
        obs, _, _, _, info = venv.step(action)
        if "assumed_camera" in info:
            agent.reset(obs, info)
    return {"env_id": env_id, "agent": agent_name, "B": B, "act_ms_median": 1e3 * float(np.median(times)),
            "loadavg_1min": __import__("os").getloadavg()[0]}


def reset_time(env_id: str, B: int = 1024, repeats: int = 2) -> dict:
    """A batched reset of B sub-envs of ``env_id`` over B (``--reset ID``): the best of ``repeats`` resets after a
    first one (which builds the caches), in ms per sub-env."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)

    venv = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    best = float("inf")
    for k in range(repeats):
        t0 = time.perf_counter()
        venv.reset(seed=1 + k)
        best = min(best, time.perf_counter() - t0)
    return {"env_id": env_id, "B": B, "reset_ms_per_env": 1e3 * best / B, "loadavg_1min": __import__("os").getloadavg()[0]}


def _ppo(make_venv, total: int) -> float:
    import torch
    from stable_baselines3 import PPO

    # One thread: a 64-unit MLP gains nothing from more, and on 2 shared cores torch's thread pool
    # made each small forward pass 20x slower (measured: 661 against 11,500 steps/s at 64 sub-envs).
    torch.set_num_threads(1)
    venv = make_venv()
    model = PPO("MultiInputPolicy", venv, n_steps=max(8, 2048 // venv.num_envs), batch_size=1024, n_epochs=2, seed=0,
                device="cpu", verbose=0)
    model.learn(min(total, 2048))  # warm-up: the first rollout builds the buffers
    t0 = time.perf_counter()
    model.learn(total, reset_num_timesteps=False)
    rate = total / (time.perf_counter() - t0)
    venv.close()
    return rate


def _subproc(n: int):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make(i):
        def thunk():
            import vs_env  # noqa: F401  (registers the ids)

            return gym.make(ENV_ID)
        return thunk

    return SubprocVecEnv([make(i) for i in range(n)], start_method="spawn")


_MEMORY_SNIPPET = r"""
import resource, numpy as np, gymnasium as gym, vs_env
venv = gym.make_vec("vs_env/FreeCamera-v1", num_envs=4096, vectorization_mode="vector_entry_point")
venv.reset(seed=0)
for _ in range(20):
    venv.step(np.zeros((4096, 6), np.float32))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def perf_vector(quick: bool = False, env_id: str | None = None, ppo: bool = True, also_single: str | None = None) -> dict:
    import vs_env

    global ENV_ID
    ENV_ID = env_id or ENV_ID

    n_single = 3000 if quick else 20000
    n_vec = 650  # longer than one episode (600 steps): every sub-env resets once
    B = 256 if quick else 1024
    out = {"single_env": {"zero_actions_steps_per_s": _single(None, n_single),
                          "planned_ibvs_steps_per_s": _single("planned-ibvs", n_single // 4)}}
    if also_single:
        out["single_env"]["also"] = {"env_id": also_single, "zero_actions_steps_per_s": _single(None, n_single, also_single)}
    out["vector_env"] = {"zero_actions": _vector(B, None, n_vec), "planned_ibvs": _vector(B, "planned-ibvs", n_vec)}
    import gymnasium as gym

    env = gym.make(ENV_ID)
    t0 = time.perf_counter()
    for s in range(20):
        env.reset(seed=s)
    single_reset = 1e3 * (time.perf_counter() - t0) / 20
    out["reset_ms_per_env"] = {"batched": out["vector_env"]["zero_actions"]["reset_ms_per_env"], "single": single_reset}
    z, p = out["vector_env"]["zero_actions"]["steps_per_s"], out["vector_env"]["planned_ibvs"]["steps_per_s"]
    out["ratios"] = {"vector_over_single": z / out["single_env"]["zero_actions_steps_per_s"],
                     "planned_ibvs_vector_over_single": p / out["single_env"]["planned_ibvs_steps_per_s"]}
    out["env_id"] = ENV_ID
    out["loadavg_1min"] = __import__("os").getloadavg()[0]
    if not ppo:
        return out
    total = 8192 if quick else 65536
    out["sb3_ppo_steps_per_s"] = {
        f"make_sb3_vec_env({n})": _ppo(lambda n=n: vs_env.make_sb3_vec_env(ENV_ID, n, seed=0), total) for n in (64, 256)
    }
    out["sb3_ppo_steps_per_s"]["SubprocVecEnv(8)"] = _ppo(lambda: _subproc(8), total // 4)
    if not quick:
        res = subprocess.run([sys.executable, "-c", _MEMORY_SNIPPET], capture_output=True, text=True, timeout=600)
        out["memory_mb_B4096"] = float(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 else res.stderr[-300:]
    out["peak_rss_mb_this_process"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def table(res: dict) -> str:
    """A readable summary of :func:`perf_vector`'s figures."""
    v, s = res["vector_env"], res["single_env"]
    rows = [
        ("single env, zero actions", f"{s['zero_actions_steps_per_s']:,.0f} steps/s"),
        ("single env, planned-ibvs", f"{s['planned_ibvs_steps_per_s']:,.0f} steps/s"),
        (f"vector env B={v['zero_actions']['B']}, zero actions, resets included",
         f"{v['zero_actions']['steps_per_s']:,.0f} steps/s ({res['ratios']['vector_over_single']:.1f}x)"),
        (f"vector env B={v['planned_ibvs']['B']}, planned-ibvs on the batch",
         f"{v['planned_ibvs']['steps_per_s']:,.0f} steps/s ({res['ratios']['planned_ibvs_vector_over_single']:.1f}x; "
         f"act {v['planned_ibvs']['act_ms']:.1f} ms, {100 * v['planned_ibvs']['act_share']:.0f}% of the loop)"),
        ("reset per env, batched / single", f"{res['reset_ms_per_env']['batched']:.3f} / {res['reset_ms_per_env']['single']:.3f} ms"),
    ]
    if "also" in s:
        rows.insert(1, (f"single {s['also']['env_id']}, zero actions", f"{s['also']['zero_actions_steps_per_s']:,.0f} steps/s"))
    rows += [(f"SB3 PPO on {k}", f"{x:,.0f} steps/s") for k, x in res.get("sb3_ppo_steps_per_s", {}).items()]
    if "memory_mb_B4096" in res:
        rows.append(("peak RSS at B=4096", f"{res['memory_mb_B4096']} MB"))
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{w}}  {b}" for a, b in rows)


if __name__ == "__main__":
    # Run as a script, this folder heads sys.path, and its controllers.py would hide the controllers package.
    here = __import__("os").path.dirname(__import__("os").path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if __import__("os").path.abspath(p or ".") != here]
    if "--act" in sys.argv:
        print(dumps_json(act_time(sys.argv[sys.argv.index("--act") + 1]), indent=2))
        sys.exit(0)
    if "--single-pair" in sys.argv:
        k = sys.argv.index("--single-pair")
        print(dumps_json(single_pair(tuple(sys.argv[k + 1:k + 3])), indent=2))
        sys.exit(0)
    if "--reset" in sys.argv:
        print(dumps_json(reset_time(sys.argv[sys.argv.index("--reset") + 1]), indent=2))
        sys.exit(0)
    env = sys.argv[sys.argv.index("--env") + 1] if "--env" in sys.argv else None
    also = sys.argv[sys.argv.index("--also-single") + 1] if "--also-single" in sys.argv else None
    res = perf_vector(quick="--quick" in sys.argv, env_id=env, ppo="--no-ppo" not in sys.argv, also_single=also)
    print(dumps_json(res, indent=2))
    print(table(res))
