"""``render_mode="human"``: gymnasium's HumanRendering window over the env's ``rgb_array`` frames.

``gymnasium.make(id, render_mode="human")`` swaps the mode for ``rgb_array`` (the env's one render mode)
and shows each frame in a pygame window (``pip install "vs-env[human]"``). The oracle: the pixels of
that window, read back from pygame, equal ``env.unwrapped.render()`` bit for bit, after the reset and
after a step. Each check runs in its own process (pygame's display is per process): under SDL's
headless ``dummy`` video driver always, and under a real X server (Xvfb) where ``xvfb-run`` exists.
"""

import shutil
import subprocess
import sys

import pytest

from vs_env.envs.servo_env import VisualServoEnv

pytest.importorskip("pygame")

_SCRIPT = """
import numpy as np, gymnasium as gym, pygame, vs_env
env = gym.make("vs_env/FreeCamera-v2", render_mode="human", width=160, height=120)
assert type(env).__name__ == "HumanRendering", env
env.reset(seed=0)
for k in range(2):
    shown = pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)
    frame = env.unwrapped.render()
    assert frame.shape == shown.shape and np.array_equal(frame, shown), (frame.shape, shown.shape)
    env.step(np.full(6, 0.2))
print("driver", pygame.display.get_driver())
env.close()
"""


def _run(prefix, extra_env):
    import os

    out = subprocess.run(prefix + [sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=300,
                         env={**os.environ, **extra_env})
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()[-1]


def test_human_window_shows_the_rgb_array_frames_under_sdls_headless_driver():
    assert _run([], {"SDL_VIDEODRIVER": "dummy"}) == "dummy"


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="no xvfb-run (apt-get install xvfb)")
def test_human_window_shows_the_rgb_array_frames_under_xvfb():
    assert _run(["xvfb-run", "-a"], {"SDL_VIDEODRIVER": "x11"}) == "x11"


def test_the_env_class_itself_points_to_gymnasium_make_for_the_human_window():
    with pytest.raises(ValueError, match=r"render_mode='human' is gymnasium's HumanRendering.*render_mode='rgb_array'"):
        VisualServoEnv(robot="free", render_mode="human")
