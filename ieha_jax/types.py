"""Parameter, state and input types of the IEHA model (MODEL.md sections 1, 2, 4).

All types are frozen dataclasses registered as JAX pytrees, so they pass through
`jit`, `grad`, `jacfwd` and `vmap` unchanged. Every field is SI; the field's
metadata carries its MODEL.md symbol, unit and source so that reports and JSON
files can be written from the type itself.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

RPM = 2.0 * math.pi / 60.0
"""One revolution per minute in rad/s."""


def _param(default: float, unit: str, doc: str, *, group: str = "known", ideal: float | None = None):
    return dataclasses.field(
        default=default,
        metadata={"unit": unit, "doc": doc, "group": group, "ideal": ideal},
    )


def _pytree_dataclass(cls):
    cls = dataclasses.dataclass(frozen=True)(cls)
    meta = [f.name for f in dataclasses.fields(cls) if f.metadata.get("static")]
    names = [f.name for f in dataclasses.fields(cls) if f.name not in meta]
    return jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=meta)


MECHANISMS: tuple[str, ...] = ("stribeck", "turbulent_leak", "fill_exponent")
"""The mechanism variants of MODEL.md section 6 (v1.2), in this canonical order."""

VARIANT_PARAMS: dict[str, tuple[str, ...]] = {
    "stribeck": ("F_S", "v_s"),
    "turbulent_leak": ("K_t",),
    "fill_exponent": ("n_fill",),
}
"""Each variant's extra parameters (MODEL.md section 6)."""


def canonical_mechanisms(names) -> tuple[str, ...]:
    """The variants named, in `MECHANISMS` order, without repeats; `ValueError` naming an
    unknown one."""
    names = tuple(names)
    unknown = [n for n in names if n not in MECHANISMS]
    if unknown:
        raise ValueError(f"unknown mechanism variant(s) {unknown}; the variants (MODEL.md section 6) are "
                         f"{', '.join(MECHANISMS)}")
    return tuple(m for m in MECHANISMS if m in names)


@_pytree_dataclass
class Params:
    """Every parameter of MODEL.md section 4 with its nominal (default) value.

    Fields in group ``"unknown"`` are the six loss parameters that identification
    estimates; their default is MODEL.md's "typical prototype" column and their
    ``ideal`` metadata the seed's lossless model. Any field may be freed for a fit.
    """

    # --- Table 1 of the seed ---------------------------------------------------
    m: Any = _param(10.0, "kg", "`m`: payload mass, seed Table 1")
    S_v: Any = _param(2.35e-4, "m^2", "`S_v`: active section of the linear actuator, seed Table 1")
    m_e: Any = _param(0.09, "kg", "`m_e`: micro-pump barrel mass, seed Table 1")
    N_p: Any = _param(15.0, "-", "`N_p`: number of pistons, seed Table 1")
    S_p: Any = _param(1.9e-5, "m^2", "`S_p`: surface of one piston, seed Table 1")
    S_e: Any = _param(1.64e-4, "m^2", "`S_e`: active surface of the barrel, seed Table 1")
    E_max: Any = _param(5e-4, "m", "`E_max`: maximal eccentricity (barrel end stops), seed Table 1")
    R: Any = _param(2.5e-3, "m", "`R`: micro-valve radius, seed Table 1")
    omega: Any = _param(
        3000.0 * RPM,
        "rad/s",
        "`omega`: nominal shaft speed, seed Table 1; scenarios use it when they give no speed "
        "(the simulation itself always takes omega(t) from its inputs)",
    )
    rho: Any = _param(840.0, "kg/m^3", "`rho`: fluid density, seed Table 1")
    P0: Any = _param(1e5, "Pa", "`P0`: micro-valve source pressure, seed Table 1")
    # --- stated assumptions of MODEL.md ---------------------------------------
    B: Any = _param(1.6e9, "Pa", "`B`: bulk modulus (compressibility 1/16,000 bar^-1), seed section 2.1")
    L0: Any = _param(0.1, "m", "`L0`: actuator stroke, MODEL.md assumption")
    V0: Any = _param(2e-6, "m^3", "`V0`: dead volume of the actuator side, MODEL.md assumption")
    V_e: Any = _param(3.3e-7, "m^3", "`V_e`: valve chamber volume (S_e x 2 mm), MODEL.md assumption")
    p_tr: Any = _param(1e3, "Pa", "`p_tr`: laminar regularisation of the orifice square root, MODEL.md section 3")
    x_eps: Any = _param(1e-6, "m", "`x_eps`: regularisation of the valve flow direction, MODEL.md section 3")
    v_eps: Any = _param(1e-3, "m/s", "`v_eps`: regularisation of Coulomb friction, MODEL.md section 3")
    k_stop: Any = _param(1e7, "N/m", "`k_stop`: stiffness of the barrel end stops, MODEL.md assumption")
    c_stop: Any = _param(200.0, "N s/m", "`c_stop`: damping of the barrel end stops, MODEL.md assumption")
    # --- controller (seed section 3.3, gains read in SI units) -----------------
    k_p: Any = _param(0.01, "-", "`k_p`: proportional gain [m of X per m of error], seed section 3.3")
    k_i: Any = _param(0.3, "1/s", "`k_i`: integral gain [m of X per m s of integrated error], seed section 3.3")
    X_max: Any = _param(1e-3, "m", "`X_max`: saturation of the valve command, seed section 3.3")
    k_ff: Any = _param(
        0.0,
        "s",
        "`k_ff`: velocity feedforward gain [m of X per m/s of dY_ref/dt], MODEL.md section 3 "
        "(v1.1); 0 = the seed's PI law",
    )
    T_aw: Any = _param(
        0.05,
        "s",
        "`T_aw`: tracking time of the back-calculation anti-windup; used only when the "
        "simulation is asked for anti-windup (off by default, MODEL.md has none)",
    )
    # --- unknown loss parameters (MODEL.md section 4, "Unknown") -------------
    C_d: Any = _param(0.62, "-", "`C_d`: vena contracta (discharge) coefficient of the micro-valve", group="unknown", ideal=0.62)
    K_leak: Any = _param(5e-14, "m^3/(s Pa)", "`K_leak`: internal (laminar) leakage coefficient of the pump", group="unknown", ideal=0.0)
    omega_c: Any = _param(30.0, "rad/s", "`omega_c`: speed scale of the incomplete piston stroke", group="unknown", ideal=0.0)
    F_C: Any = _param(5.0, "N", "`F_C`: Coulomb friction of the actuator", group="unknown", ideal=0.0)
    b_v: Any = _param(800.0, "N s/m", "`b_v`: viscous friction of the actuator", group="unknown", ideal=0.0)
    b_e: Any = _param(0.5, "N s/m", "`b_e`: viscous friction of the barrel", group="unknown", ideal=0.0)
    # --- mechanism variants (MODEL.md section 6, v1.2): used only where active --
    F_S: Any = _param(10.0, "N", "`F_S`: static (breakaway) friction of the actuator, variant `stribeck`, "
                      "MODEL.md section 6 (nested value F_S = F_C)", group="variant")
    v_s: Any = _param(5e-3, "m/s", "`v_s`: Stribeck velocity, variant `stribeck`, MODEL.md section 6 "
                      "(undetermined at F_S = F_C)", group="variant")
    K_t: Any = _param(0.0, "m^3/(s Pa^0.5)", "`K_t`: turbulent leakage coefficient of the pump, variant "
                      "`turbulent_leak`, MODEL.md section 6 (nested value 0)", group="variant", ideal=0.0)
    n_fill: Any = _param(2.0, "-", "`n_fill`: exponent of the fill efficiency, variant `fill_exponent`, "
                         "MODEL.md section 6 (nested value 2)", group="variant")
    mechanisms: tuple = dataclasses.field(default=(), metadata={
        "static": True, "unit": "", "group": "static",
        "doc": "the active mechanism variants of MODEL.md section 6 (a static choice: a model without "
               "them is MODEL.md section 3, compiled to the same program as v1.1)"})

    def __post_init__(self):
        # A static field: canonical (sorted, checked) so that equal choices hash equal.
        object.__setattr__(self, "mechanisms", canonical_mechanisms(self.mechanisms))

    # ------------------------------------------------------------------------
    def replace(self, **changes) -> "Params":
        """A copy with some fields changed (unknown names raise ``ValueError``); ``mechanisms``
        may be changed too."""
        unknown = set(changes) - set(PARAM_NAMES) - {"mechanisms"}
        if unknown:
            raise ValueError(
                f"unknown parameter name(s) {sorted(unknown)}; the parameters are {list(PARAM_NAMES)}"
            )
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Field name to value, in declaration order (every parameter, not ``mechanisms``)."""
        return {name: getattr(self, name) for name in PARAM_NAMES}

    def has(self, mechanism: str) -> bool:
        """Whether the variant ``mechanism`` of MODEL.md section 6 is active (static)."""
        return mechanism in self.mechanisms

    @property
    def active_names(self) -> tuple[str, ...]:
        """The parameters of this model: PARAM_NAMES less the inactive variants' ones."""
        inactive = {n for m in MECHANISMS if m not in self.mechanisms for n in VARIANT_PARAMS[m]}
        return tuple(n for n in PARAM_NAMES if n not in inactive)

    @classmethod
    def seed_ideal(cls) -> "Params":
        """The seed's lossless model (MODEL.md section 4, column "seed ideal")."""
        return cls(**{name: param_info(name)["ideal"] for name in UNKNOWN_PARAMS})


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Params) if not f.metadata.get("static"))
UNKNOWN_PARAMS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(Params) if f.metadata["group"] == "unknown"
)
"""The six loss parameters of MODEL.md section 4 that identification estimates."""
VARIANT_PARAM_NAMES: tuple[str, ...] = tuple(n for m in MECHANISMS for n in VARIANT_PARAMS[m])


def param_info(name: str) -> dict[str, Any]:
    """Unit, doc, group, default and seed-ideal value of a parameter by name."""
    for f in dataclasses.fields(Params):
        if f.name == name:
            return {"name": name, "default": f.default, **f.metadata}
    raise ValueError(f"unknown parameter name {name!r}; the parameters are {list(PARAM_NAMES)}")


@_pytree_dataclass
class State:
    """The state of MODEL.md section 2 (SI units)."""

    E: Any
    """`E`: barrel eccentricity [m]."""
    dE: Any
    """`dE`: barrel eccentricity rate [m/s]."""
    phi: Any
    """`phi`: half pressure difference of the valve chambers, P_e1 = P0/2 + phi [Pa]."""
    Y: Any
    """`Y`: payload position [m]."""
    dY: Any
    """`dY`: payload velocity [m/s]."""
    P_v: Any
    """`P_v`: actuator load pressure P_v1 - P_v2 [Pa]."""
    z: Any
    """`z`: PI integrator state, integral of the error [m s]; constant in open loop."""

    def to_array(self) -> jax.Array:
        return jnp.stack([jnp.asarray(getattr(self, n)) for n in STATE_NAMES], axis=-1)

    @classmethod
    def from_array(cls, y) -> "State":
        return cls(*(y[..., i] for i in range(len(STATE_NAMES))))


STATE_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(State))


@_pytree_dataclass
class InputValues:
    """The inputs of MODEL.md section 1 at one instant (SI units)."""

    X: Any
    """`X`: micro-valve spool position (open loop); ignored in closed loop [m]."""
    F_c: Any
    """`F_c`: external force on the payload, positive opposes positive motion [N]."""
    omega: Any
    """`omega`: shaft speed [rad/s]."""
    theta: Any
    """`theta`: shaft angle, integral of omega from theta(0) = 0 [rad]."""
    Y_ref: Any
    """`Y_ref`: position reference (closed loop only) [m]."""
    dY_ref: Any = 0.0
    """`dY_ref/dt`: slope of the piecewise-linear reference between its samples (0 after
    the last one), the velocity feedforward's input (closed loop only) [m/s], MODEL.md
    section 3 (v1.1)."""
