"""Differential-drive robot kinematics (paper Eq. 14-16, Table 7; SPEC section 2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def linear_velocity(command, min_linear_velocity):
    """The linear velocity (m/s) a command v in [-1, 1] (Eq. 8) drives at when the robot's lowest is
    ``min_linear_velocity``: [-1, 1] maps linearly onto [min, 1], and at -1 the command is v itself, bit
    for bit (SPEC section 9)."""
    low = min_linear_velocity
    return jnp.where(low == -1.0, command, low + 0.5 * (command + 1.0) * (1.0 - low))


def linear_command(velocity, min_linear_velocity):
    """The inverse of ``linear_velocity``: the command in [-1, 1] that drives at ``velocity`` m/s."""
    low = min_linear_velocity
    return jnp.where(low == -1.0, velocity, 2.0 * (velocity - low) / (1.0 - low) - 1.0)


def clip_wheel_speeds(v, omega, wheel_radius, track_width, max_wheel_speed):
    """Clip (v, omega) through the wheel speeds wL, wR (rad/s), as MATLAB ``differentialDriveKinematics``."""
    w_left = (v - omega * track_width / 2.0) / wheel_radius
    w_right = (v + omega * track_width / 2.0) / wheel_radius
    # Within the limit (always, for the default unlimited wheels) (v, omega) pass through untouched:
    # the float32 round trip through the wheel speeds would otherwise turn 1 into 1 + 1 ulp.
    within = (jnp.abs(w_left) <= max_wheel_speed) & (jnp.abs(w_right) <= max_wheel_speed)
    w_left = jnp.clip(w_left, -max_wheel_speed, max_wheel_speed)
    w_right = jnp.clip(w_right, -max_wheel_speed, max_wheel_speed)
    v_clipped = wheel_radius * (w_right + w_left) / 2.0  # Eq. 14 with the MATLAB convention
    omega_clipped = wheel_radius * (w_right - w_left) / track_width
    return jnp.where(within, v, v_clipped), jnp.where(within, omega, omega_clipped)


def unicycle_exact(pose: jax.Array, v, omega, dt) -> jax.Array:
    """Exact arc of x' = v cos(theta), y' = v sin(theta), theta' = omega over ``dt`` (Eq. 16).

    Written with sinc so the straight-line limit omega -> 0 needs no branch: the chord of the arc has
    length v dt sinc(omega dt / 2) and points along the mid-arc heading theta + omega dt / 2.
    """
    x, y, theta = pose[0], pose[1], pose[2]
    half = omega * dt / 2.0
    chord = v * dt * jnp.sinc(half / jnp.pi)  # jnp.sinc(z) = sin(pi z) / (pi z)
    mid = theta + half
    return jnp.stack([x + chord * jnp.cos(mid), y + chord * jnp.sin(mid), theta + omega * dt])


def unicycle_euler(pose: jax.Array, v, omega, dt) -> jax.Array:
    """Forward-Euler step of the unicycle (Eq. 16), the option closest to a fixed-step Simulink solver."""
    x, y, theta = pose[0], pose[1], pose[2]
    return jnp.stack([x + v * jnp.cos(theta) * dt, y + v * jnp.sin(theta) * dt, theta + omega * dt])


INTEGRATORS = {"exact": unicycle_exact, "euler": unicycle_euler}


def sanitize_action(action: jax.Array, low=-1.0, high=1.0):
    """Replace non-finite entries by 0 and clip to [low, high] (Eq. 8); also return whether any was non-finite."""
    finite = jnp.isfinite(action)
    clean = jnp.clip(jnp.where(finite, action, 0.0), low, high)
    return clean, ~jnp.all(finite)
