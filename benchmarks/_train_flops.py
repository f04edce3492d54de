"""FLOPs, compiled-program statistics and timing for benchmarks/train_throughput.py."""

from __future__ import annotations

import time

def mlp_layers(n_in: int, hidden: tuple[int, ...], heads: tuple[int, ...]) -> list[tuple[int, int]]:
    """(in, out) of every dense layer: the ReLU trunk, then each head on the last hidden layer."""
    dims = [n_in, *hidden]
    return list(zip(dims[:-1], dims[1:])) + [(dims[-1], h) for h in heads]


def analytic_update_flops(obs: int, act: int, hidden: tuple[int, ...], batch: int) -> dict:
    """Matmul FLOPs (2 per multiply-add) of one SAC update, counted from the layer sizes.

    Per sample: critic loss = actor forward on s' + 2 target critics forward + 2 critics forward and
    backward (weight gradients everywhere, input gradients below the first layer); actor loss = actor
    forward + 2 critics forward + their input gradients (down to the action) + the actor's backward.
    Bias adds, activations, the tanh-Gaussian and Adam are left out (XLA's count includes them).
    """
    actor = mlp_layers(obs, hidden, (act, act))  # mean and std heads (Figure 3)
    critic = mlp_layers(obs + act, hidden, (1,))  # Figure 4
    fwd_a = sum(i * o for i, o in actor)
    fwd_c = sum(i * o for i, o in critic)
    in_grad_a = fwd_a - actor[0][0] * actor[0][1]  # no cotangent for the observation input
    in_grad_c_no_first = fwd_c - critic[0][0] * critic[0][1]
    critic_loss = fwd_a + 2 * fwd_c + 2 * (fwd_c + fwd_c + in_grad_c_no_first)
    actor_loss = fwd_a + 2 * (fwd_c + fwd_c) + fwd_a + in_grad_a
    macs = batch * (critic_loss + actor_loss)
    return {"update_flops": 2 * macs, "critic_loss_flops": 2 * batch * critic_loss,
            "actor_loss_flops": 2 * batch * actor_loss, "act_flops": 2 * fwd_a,
            "actor_params": sum(i * o + o for i, o in actor), "critic_params": 2 * sum(i * o + o for i, o in critic)}


def xla_flops(compiled) -> float | None:
    """The 'flops' entry of a compiled program's cost analysis, where the backend provides one."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend or version implements it
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost or "flops" not in cost:
        return None
    return float(cost["flops"])


def memory_of(compiled) -> dict | None:
    """XLA's buffer sizes for a compiled program (arguments, outputs, temporaries), in bytes."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001
        return None
    if m is None:
        return None
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes", "temp_size_in_bytes",
            "generated_code_size_in_bytes")
    return {k: int(getattr(m, k)) for k in keys if hasattr(m, k)}


def aot_compile(jitted, *args):
    """Lower and compile ``jitted`` for ``args``; returns (compiled, seconds, XLA memory sizes, XLA flops)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    seconds = time.perf_counter() - t0
    return compiled, seconds, memory_of(compiled), xla_flops(compiled)


def timed(fn, *args):
    """Call ``fn(*args)``, wait for the result; returns (result, seconds)."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0
