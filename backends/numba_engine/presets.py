"""Contact-model presets of the built-in engine: ``NumbaBackend(contact_model=NAME)``.

A preset is one consistent set of the engine's modelling choices, each taken from the code it
is named after.  The choices (columns of :data:`PRESETS`) and where they act:

``rolling_law``
    ``"edem"`` -- EDEM's standard rolling friction, Ai et al. (2011) "type A" constant
    directional torque: ``tau_i = -mu_r F_n R_i w_i/|w_i|`` on each body's *own* angular
    velocity, applied in the kick with a stop limiter (it never starts a body at rest turning
    nor reverses a rotation; :mod:`.integrate`).
    ``"edem-rvd"`` -- EDEM's relative-velocity-dependent model (Altair EDEM manual, "RVD
    Rolling Friction"; Zhou et al. 1999, Powder Technology 102): ``tau_i = -mu_r F_n R* w_hat``
    with ``w_hat`` the direction of the part of the *relative* angular velocity
    ``w_i - w_j`` (a wall: ``w_i``) that lies in the contact plane, ``tau_j = -tau_i``, so two
    bodies spinning together feel none.  The couples of a body are summed and applied in the
    kick no further than stopping the body's rotation about their axis (the standard model's
    limiter, BRIEF §2): a body at rest is never started by rolling friction, a slowly rolling one
    does not oscillate, and a body at rest is held exactly (the direction is taken from the
    velocities predicted without the rolling couples, so a sustained torque finds its counter-
    couple).  A couple that would only spin a body up (at rest against a spinning partner) is not
    applied to it.
    ``"cdt"`` -- LIGGGHTS 3.8 ``rolling_friction cdt``: ``tau = mu_r k_n delta R* w_r/|w_r|``
    with the *elastic* normal force ``k_n delta`` only, ``w_r = w_i - w_j`` (a wall: ``w_i``),
    then the component along the contact normal is removed (so ``|tau|`` shrinks with the
    twist part of ``w_r``, it is not renormalised); no limiter: near rest the torque flips
    sign from step to step and a body creeps, as in LIGGGHTS.
    ``"epsd2"`` -- LIGGGHTS 3.8 ``rolling_friction epsd2`` (the elastic-plastic spring of Ai
    et al. 2011 "type C" with Iwashita & Oda's stiffness, 1998, J. Eng. Mech. 124): a rolling
    torque kept per contact, incremented by ``k_r dt w_t`` (``w_t`` the tangential part of the
    relative angular velocity; on a wall LIGGGHTS scales it by ``(R - delta/2)/(R - delta)``),
    ``k_r = k_t R*^2`` with ``k_t = 8 G* sqrt(R* delta)``, capped at ``mu_r |F_n| R*`` (the
    total normal force, damping included), never rotated with the contact, cleared when the
    contact opens (LIGGGHTS 3.8 keeps a separated sphere pair's springs while the pair stays in
    its neighbour list: docs/liggghts.md); no damping torque.
``rolling_arm``
    Lever arm of the rolling torque: ``"com_distance"`` (contact point to the body's centre of
    mass, EDEM's ``R_i``), ``"perpendicular"`` (that distance perpendicular to the body's
    angular velocity), ``"reduced_radius"`` (``R* = R_i R_j/(R_i + R_j)`` of the two spheres,
    the sphere radius on a wall).
``twist_resisted``
    Whether rolling friction also opposes the relative spin about the contact normal.
``damping``
    ``"body"``: the effective mass of each of the ``n`` simultaneous sphere contacts of one
    body pair (or body and wall) is ``m*/n``, so a straw landing flat on its five spheres
    rebounds with the input restitution.  ``"sphere_pair"``: every sphere contact is damped
    with the whole bodies' ``m*``, as LIGGGHTS' ``fix multisphere`` does (each sphere carries
    its body's mass) -- the impact of five simultaneous contacts is over-damped.
``clamp_normal_force``
    Whether the total normal force is clamped at >= 0 (LIGGGHTS' ``limitForce``; off in both
    codes by default).
``tangential``
    ``"edem"``: the history is rotated into the current tangent plane keeping its length, then
    incremented; the Coulomb cap ``mu_s max(F_n, 0)`` applies to spring plus damping.
    ``"liggghts"`` (``tangential history``): the history is incremented, then projected onto the
    tangent plane (its length shrinks); the *spring* force is compared with
    ``mu_s |F_n|``; when it slides, the damping force is dropped.
``contact_velocity``
    ``"predicted"``: contact forces see the velocities predicted at the end of the step
    (second-order damping); ``"half_step"``: the mid-step velocities of velocity Verlet, as
    LAMMPS and LIGGGHTS use them (docs/liggghts.md "Time step": a rebound deficit of 6.8 % in
    height at 20 % of the Rayleigh time).

Every preset compiles into the same kernels: the choices are integer codes read per block
of contacts or per contact (``ip`` in :mod:`.forces`, ``fp[FP_PREDICT]`` in
:mod:`.integrate`), so there is one compilation for all presets.

This module is plain Python (no numba) so that option checking can import it cheaply.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from straw_errors import ConfigError

# integer codes (ip[...] in forces.py)
ROLL_EDEM, ROLL_RVD, ROLL_CDT, ROLL_EPSD2 = 0, 1, 2, 3
ARM_CODES = {"com_distance": 0, "perpendicular": 1, "reduced_radius": 2}
ROLL_CODES = {"edem": ROLL_EDEM, "edem-rvd": ROLL_RVD, "cdt": ROLL_CDT, "epsd2": ROLL_EPSD2}

DEFAULT_CONTACT_MODEL = "edem"


@dataclass(frozen=True)
class ContactModel:
    """One preset: the engine's modelling choices (see the module docstring)."""

    name: str
    rolling_law: str
    rolling_arm: str              # the preset's default lever arm
    rolling_arms: tuple           # lever arms accepted with this preset
    clamp_normal_force: bool      # the preset's default
    clamp_values: tuple           # values of clamp_normal_force accepted with this preset
    twist_resisted: bool
    damping: str                  # "body" | "sphere_pair"
    tangential: str               # "edem" | "liggghts"
    contact_velocity: str         # "predicted" | "half_step"
    revision: int                 # bumped when the preset's results change (part of version())
    summary: str

    def describe(self) -> dict:
        """The choices other than the lever arm and the clamp (which a run reports as it ran them) as a
        plain dict, for diagnostics."""
        d = asdict(self)
        for k in ("rolling_arm", "rolling_arms", "clamp_normal_force", "clamp_values", "summary"):
            d.pop(k)
        return d


PRESETS = {
    "edem": ContactModel(
        "edem", "edem", "com_distance", ("com_distance", "perpendicular"), False, (False, True),
        twist_resisted=True, damping="body", tangential="edem", contact_velocity="predicted", revision=0,
        summary="EDEM standard rolling friction (type A, each body's own angular velocity), "
                "body-level damping: the engine's original behaviour"),
    "edem-rvd": ContactModel(
        "edem-rvd", "edem-rvd", "reduced_radius", ("reduced_radius",), False, (False, True),
        twist_resisted=False, damping="body", tangential="edem", contact_velocity="predicted", revision=1,
        summary="EDEM relative-velocity-dependent rolling friction (mu_r F_n R* on the relative "
                "rotation in the contact plane), otherwise as edem"),
    "liggghts-cdt": ContactModel(
        "liggghts-cdt", "cdt", "reduced_radius", ("reduced_radius",), False, (False,),
        twist_resisted=False, damping="sphere_pair", tangential="liggghts", contact_velocity="half_step",
        revision=1,
        summary="LIGGGHTS 3.8 'model hertz tangential history rolling_friction cdt' with fix multisphere "
                "damping, its tangential history and mid-step contact velocities"),
    "liggghts-epsd2": ContactModel(
        "liggghts-epsd2", "epsd2", "reduced_radius", ("reduced_radius",), False, (False,),
        twist_resisted=False, damping="sphere_pair", tangential="liggghts", contact_velocity="half_step",
        revision=1,
        summary="LIGGGHTS 3.8 'model hertz tangential history rolling_friction epsd2' with fix multisphere "
                "damping, its tangential history and mid-step contact velocities"),
}


def _fmt(values) -> str:
    vals = [repr(v) for v in values]
    return vals[0] if len(vals) == 1 else ", ".join(vals[:-1]) + " or " + vals[-1]


def resolve(contact_model, rolling_arm=None, clamp_normal_force=None) -> tuple[ContactModel, str, bool]:
    """The preset and the lever arm and clamp it runs with.

    ``None`` for ``rolling_arm`` or ``clamp_normal_force`` takes the preset's value; an explicit
    value must be one the preset accepts.  Raises :class:`straw_errors.ConfigError` naming the
    key, the value and what is accepted.
    """
    if not isinstance(contact_model, str) or contact_model not in PRESETS:
        raise ConfigError(f"The 'contact_model' parameter of NumbaBackend must be {_fmt(PRESETS)}. "
                          f"Got {contact_model!r} instead.")
    cm = PRESETS[contact_model]
    arm = cm.rolling_arm if rolling_arm is None else rolling_arm
    if arm not in ARM_CODES:
        raise ConfigError(f"The 'rolling_arm' parameter of NumbaBackend must be {_fmt(ARM_CODES)}. "
                          f"Got {rolling_arm!r} instead.")
    if arm not in cm.rolling_arms:
        raise ConfigError(f"The 'rolling_arm' parameter of NumbaBackend(contact_model={cm.name!r}) must be "
                          f"{_fmt(cm.rolling_arms)} (the preset's rolling law, {cm.rolling_law}, sets its "
                          f"lever arm). Got {rolling_arm!r} instead.")
    clamp = cm.clamp_normal_force if clamp_normal_force is None else clamp_normal_force
    if not isinstance(clamp, bool):
        raise ConfigError(f"The 'clamp_normal_force' parameter of NumbaBackend must be True or False. "
                          f"Got {clamp_normal_force!r} instead.")
    if clamp not in cm.clamp_values:
        raise ConfigError(f"The 'clamp_normal_force' parameter of NumbaBackend(contact_model={cm.name!r}) must "
                          f"be {_fmt(cm.clamp_values)} (the preset follows LIGGGHTS' default, limitForce off). "
                          f"Got {clamp_normal_force!r} instead.")
    return cm, arm, clamp


__all__ = ["ContactModel", "PRESETS", "DEFAULT_CONTACT_MODEL", "resolve", "ROLL_EDEM", "ROLL_RVD", "ROLL_CDT",
           "ROLL_EPSD2", "ARM_CODES", "ROLL_CODES"]
