"""Write the README's frame and GIF: ALLIANCE on the default orchard, seed 0, with
robot 2 failing at t = 260 s.

    .venv/bin/python scripts/readme_images.py [OUT_DIR]   (default docs/img)

Writes ``orchard_frame.png`` (the frame at t = 230 s) and ``orchard.gif`` (t = 140 s
to 320 s, one frame per simulated second, 10 frames per second).
"""

from __future__ import annotations

import os
import sys

import imageio.v2 as imageio

from alliance_marl.envs import orchard_v0
from alliance_marl.policies.registry import make_policy

FRAME_AT, GIF_FROM, GIF_TO, EVERY = 230.0, 140.0, 320.0, 1.0


def main(out: str = "docs/img") -> None:
    os.makedirs(out, exist_ok=True)
    env = orchard_v0.parallel_env("default", render_mode="rgb_array",
                                  faults=({"kind": "fail", "robot": 2, "at": 260.0},))
    pol = make_policy("alliance", env)
    pol.reset(seed=0)
    obs, _ = env.reset(seed=0)
    frames, next_t = [], GIF_FROM
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
        t = env.unwrapped.world.t
        if t >= next_t - 1e-9 and t <= GIF_TO + 1e-9:
            frames.append(env.render())
            next_t += EVERY
        if abs(t - FRAME_AT) < 1e-9:
            imageio.imwrite(os.path.join(out, "orchard_frame.png"), env.render())
        if t > GIF_TO:
            break
    imageio.mimsave(os.path.join(out, "orchard.gif"), frames, duration=100, loop=0)
    print(f"wrote {out}/orchard_frame.png and {out}/orchard.gif ({len(frames)} frames)")


if __name__ == "__main__":
    main(*sys.argv[1:])
