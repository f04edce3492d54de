"""A committed policy driven from the paper start and from a random start, and animated.

    python examples/drive_policy.py --policy remedy --out drive.gif
"""

import argparse

import jax.numpy as jnp

import jaxnav
import jaxnav.render


def main(argv=None) -> dict:
    """Drive the policy, print how each episode ended, and write a GIF of the second one."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="remedy", help="a committed policy's name or a policy file's path")
    parser.add_argument("--out", default="drive.gif", help="where to write the animation")
    parser.add_argument("--frames", type=int, default=40, help="frames in the animation")
    args = parser.parse_args(argv)

    policy = jaxnav.load_policy(args.policy)
    paper = policy.episode()  # from the start the policy was trained with
    print(f"from the trained start: {paper['ended']} after {paper['steps']} steps")

    start = jnp.asarray([24.28, 17.05, 0.95])  # 24 m of obstacle-free path from the target, beyond wall B
    ep = policy.episode(start)
    print(f"from {start.tolist()}: {ep['ended']} after {ep['steps']} steps")
    jaxnav.render.animate(policy.params.replace(start=start), ep["poses"], args.out, ranges=ep["ranges"],
                          max_frames=args.frames, figsize=(5, 5), dpi=60, title=args.policy)
    print(f"wrote {args.out}")
    return {"paper": paper["ended"], "random": ep["ended"]}


if __name__ == "__main__":
    main()
