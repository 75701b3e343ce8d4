"""Physics backends behind :class:`mdc_env.sim.base.SimBackend`."""

from mdc_env.sim.base import SimBackend

__all__ = ["SimBackend", "make_backend", "BACKENDS"]

BACKENDS = ("pybullet", "kinematic")


def make_backend(name: str, **kwargs: object) -> SimBackend:
    """A backend by name; pybullet is imported only when asked for."""
    if name == "pybullet":
        from mdc_env.sim.pybullet import PyBulletSim

        return PyBulletSim(**kwargs)  # type: ignore[arg-type]
    if name == "kinematic":
        from mdc_env.sim.kinematic import KinematicSim

        return KinematicSim(**kwargs)  # type: ignore[arg-type]
    raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
