"""``dsact eval``: play a saved policy on its env (and render a GIF)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..config import ConfigError
from .common import HELP_FORMAT, add_policy_argument, positive_int, which


def add_parser(sub) -> None:
    e = sub.add_parser("eval", help="evaluate a saved policy on its env",
                       formatter_class=HELP_FORMAT)
    add_policy_argument(e, "run_dir")
    e.add_argument("--episodes", type=positive_int, default=10,
                   help="deterministic episodes played")
    e.add_argument("--seed", type=int, default=0,
                   help="the start states: episode k starts from the k-th seed of"
                        " SeedSequence([SEED, 0])")
    e.add_argument("--render-video", type=Path, default=None, metavar="FILE",
                   help="write the first episode as an animated GIF (FILE must end in .gif)")
    e.add_argument("--video-steps", type=positive_int, default=None, metavar="N",
                   help="record only the episode's first N env steps in the video (default:"
                        " all of them; software OpenGL renders a MuJoCo frame in about 0.1 s"
                        " of CPU, so a 1,000-step episode takes minutes)")
    e.add_argument("--overwrite", action="store_true",
                   help="replace an existing --render-video file")
    e.add_argument("--json", action="store_true", help="print the results as one JSON line")


def run(args) -> int:
    import numpy as np

    from ..api import evaluate_policy
    from ..config import check_seed
    from ..envs import make_run_env
    from ..policy.export import load_any, player_env_config, player_info, policy_file
    from ..runs.outputs import check_output_file, to_json

    check_seed(args.seed, "--seed")
    if args.video_steps is not None and args.render_video is None:
        raise ConfigError("--video-steps needs --render-video FILE.gif")
    if args.render_video is not None:
        check_output_file(args.render_video, "--render-video", (".gif",),
                          overwrite=args.overwrite)
    source = args.run_dir
    chosen = which(args, source)
    act = load_any(source, chosen)
    info = player_info(act)
    env_id = info["env_id"]
    rc = player_env_config(info, source)
    if info["env_settings"].get("env_backend", "gymnasium") != "gymnasium":
        print(f"dsact: note: {source} was trained on {info['env_settings']['env_backend']}'s"
              f" {env_id}; dsact eval plays gymnasium's, whose episodes may differ (CarRacing:"
              " other tracks)", file=sys.stderr, flush=True)
    written = 0
    if args.render_video is not None:
        frames, most = [], args.video_steps or float("inf")
        env = make_run_env(rc, render_mode="rgb_array")

        def record(t):
            if len(frames) < most:
                frames.append(env.render())

        evaluate_policy(act, env, 1, args.seed, on_frame=record)
        env.close()
        written = _write_gif(args.render_video, frames)
    returns = evaluate_policy(act, None, args.episodes, args.seed, return_episode_rewards=True)
    path = policy_file(source, chosen)
    res = {"run_dir": str(source), "policy": path.name, "env_id": env_id,
           "episodes": args.episodes, "return_mean": float(np.mean(returns)),
           "return_std": float(np.std(returns)), "returns": [float(r) for r in returns]}
    if args.json:
        print(to_json(res))
    else:
        print(f"{env_id}: {args.episodes} episodes, return {res['return_mean']:.2f} +-"
              f" {res['return_std']:.2f} ({path})")
        if written:
            print(f"video: {args.render_video} ({written} frames)")
    return 0


def _write_gif(path: Path, frames) -> int:
    """Write every second frame (25 fps) as an animated GIF; returns the frames the file
    holds (read back: the GIF writer merges identical consecutive frames)."""
    from PIL import Image

    from ..runs.outputs import writing

    if not frames:
        raise ConfigError("the env rendered no frames")
    images = [Image.fromarray(f) for f in frames[::2]]
    with writing(path) as f:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=40,
                       loop=0)
    with Image.open(path) as gif:
        return gif.n_frames
