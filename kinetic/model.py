"""The N-planes model as data (paper Eqs. (1), (9), (16); flux form of the physics notes).

A :class:`Model` is a column of ``n_planes`` stacked planes, plane 0 at the bottom, holding one
or more grain species.  Species i has a size ``s_i`` (sites per grain), its own gravity ratio
``x_i = p_up/p_down``, an activity ``f_i`` and a mobility ``g_i`` of the target plane's occupied
volume fraction ``u_k = sum_i s_i rho^i_k``.  The currents across bond (k, k+1) are

    A^i_k = p_up_i   f_i(rho^i_k)     g_i(u_{k+1})      (up)
    B^i_k = p_down_i f_i(rho^i_{k+1}) g_i(u_k)          (down)

and ``d rho^i_k/dt = J^i_{k-1} - J^i_k`` with ``J = A - B`` and zero flux through the floor and
the lid.  All three solvers (master equation, KMC, continuum) read the same model.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np
from scipy.special import xlogy

from . import _validate
from ._entropy import QuadratureEntropy, frustrated_entropy, frustrated_volume_entropy
from .activity_mobility import FrustratedMobility, Function, Identity, UserFunction

__all__ = ["Model", "Species"]


@dataclass(frozen=True)
class Species:
    """One grain species.

    Attributes
    ----------
    name : str
        Label used in results (``"grain"``, ``"small"``, ``"big"``, ...).
    size : float
        Sites occupied by one grain (1 for monodisperse and small grains, ``alpha`` for big).
    x : float
        Gravity ratio ``p_up/p_down`` in [0, 1] for this species.
    activity : Function
        ``f_i`` of the species' own density.
    mobility : Function
        ``g_i`` of the total occupied volume fraction of the target plane.
    """

    name: str
    size: float
    x: float
    activity: Function
    mobility: Function

    @property
    def p_up(self) -> float:
        return self.x / (1.0 + self.x)

    @property
    def p_down(self) -> float:
        return 1.0 / (1.0 + self.x)

    @property
    def gamma(self) -> float:
        """Inverse temperature ``log(1/x)`` (infinite at x = 0)."""
        return np.inf if self.x == 0.0 else -np.log(self.x)


@dataclass(frozen=True, eq=False)
class Model:
    """An N-planes model; build it with :meth:`monodisperse`, :meth:`bidisperse` or :meth:`general`.

    Densities are arrays of shape ``(n_species, n_planes)``: the fraction of plane k's capacity
    filled by species i (grains of species i per site).

    A model may also be built by hand, ``Model(n_planes, species, kind)`` with ``kind`` a free
    label (e.g. ``"custom"``); everything that reads a model (master equation, KMC, stationary
    profiles, free energy, linear noise) then works from the species alone, never from
    ``kind``.  Construction checks what that needs and raises ``ValueError`` otherwise:

    * every size is >= 1 (a grain fills at least one site) and every x is in [0, 1];
    * activities are :class:`~kinetic.Identity` or :class:`~kinetic.UserFunction`, mobilities
      :class:`~kinetic.FrustratedMobility` or :class:`~kinetic.UserFunction`; user functions
      pass the checks of :meth:`general`;
    * with several species, every activity is the identity (the stationary states are then
      ``rho^i_k = c_i x_i^k g_i(u_k)``) and the mobilities are ``g_i(u) = g_i(0) h(u)^{s_i}``
      for one function h (checked on a 1000-point grid of [0, 1) to 1e-8): the condition for
      an entropy ``S`` with ``dS/drho^i = log(g_i(u)/rho^i)`` to exist, i.e. for the Lyapunov
      functional of :func:`kinetic.free_energy` (physics notes "Bidisperse model":
      ``D^b = (D^s)^alpha`` gives the bidisperse model its entropy).
    """

    n_planes: int
    species: tuple[Species, ...]
    kind: str
    parameters: Mapping = field(default_factory=dict)
    _entropy: Callable | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        _validate.integer("n_planes", self.n_planes, minimum=2)
        if not isinstance(self.kind, str) or not self.kind:
            raise ValueError(f"kind must be a non-empty string (a label), got {self.kind!r}")
        species = self.species
        if isinstance(species, Species):
            species = (species,)
        species = tuple(species) if isinstance(species, list | tuple) else None
        if not species or not all(isinstance(s, Species) for s in species):
            raise ValueError("species must be a non-empty tuple of kinetic.Species")
        object.__setattr__(self, "species", species)
        names = [s.name for s in species]
        if len(set(names)) != len(names) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"species names must be distinct strings, got {names}")
        for sp_ in species:
            _check_species(sp_, label="" if len(species) == 1 else f" of species {sp_.name!r}")
        if len(species) > 1:
            _check_several_species(species)

    def __getstate__(self) -> dict:
        """Pickle (Dask, checkpoints, a Trajectory's ``model``): ``parameters`` as a plain
        dict and without the cached entropy, rebuilt on first use.  A general model pickles
        when its user functions do (module-level functions do; lambdas and closures need a
        pickler such as cloudpickle)."""
        state = dict(self.__dict__)
        state["parameters"] = dict(self.parameters)
        state["_entropy"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        state["parameters"] = MappingProxyType(dict(state.get("parameters", {})))
        self.__dict__.update(state)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def monodisperse(cls, n_planes: int, x: float, alpha: float = 1.0, d0: float = 1.0) -> Model:
        """Paper Eq. (1): ``f = rho``, ``g = (1-rho) D(rho)``, ``D = d0 exp(-alpha/(1-rho))``.

        Parameters
        ----------
        n_planes : int
            Number of planes K >= 2.
        x : float
            ``p_up/p_down`` in [0, 1]; x = 0 allows no upward move (the rest phase of a tap).
        alpha : float
            Frustration ``alpha >= 0``; 0 gives the "naive" mobility D = d0 (simple exclusion).
        d0 : float
            Bare mobility ``d0 > 0`` (a time scale).
        """
        n_planes = _validate.integer("n_planes", n_planes, minimum=2)
        x = _validate.real("x", x, low=0.0, high=1.0)
        alpha = _validate.real("alpha", alpha, low=0.0)
        d0 = _validate.real("d0", d0, low=0.0, low_open=True)
        grain = Species("grain", 1.0, x, Identity(), FrustratedMobility(d0, alpha, 1.0))
        params = {"n_planes": n_planes, "x": x, "alpha": alpha, "d0": d0}
        return cls(n_planes, (grain,), "monodisperse", MappingProxyType(params))

    @classmethod
    def bidisperse(
        cls, n_planes: int, x: float, alpha: float = 2.0, x_big: float | None = None
    ) -> Model:
        """Paper Eq. (9): small grains (one site) and big grains (``alpha`` sites), in that order.

        ``D^s(u) = (1-u) exp(-1/(1-u))`` and ``D^b(u) = (1-u)^alpha exp(-alpha/(1-u))`` of the
        total volume fraction ``u = rho^s + alpha rho^b``.

        Parameters
        ----------
        n_planes : int
            Number of planes K >= 2.
        x : float
            ``p_up/p_down`` of the small grains, in [0, 1].
        alpha : float
            Size and frustration of the big grains, ``alpha >= 1``.
        x_big : float, optional
            Separate gravity ratio of the big grains in [0, 1]; default ``x``.
        """
        n_planes = _validate.integer("n_planes", n_planes, minimum=2)
        x = _validate.real("x", x, low=0.0, high=1.0)
        alpha = _validate.real("alpha", alpha, low=1.0)
        x_big = x if x_big is None else _validate.real("x_big", x_big, low=0.0, high=1.0)
        small = Species("small", 1.0, x, Identity(), FrustratedMobility(1.0, 1.0, 1.0))
        big = Species("big", alpha, x_big, Identity(), FrustratedMobility(1.0, alpha, alpha))
        params = {"n_planes": n_planes, "x": x, "alpha": alpha, "x_big": x_big}
        return cls(n_planes, (small, big), "bidisperse", MappingProxyType(params))

    @classmethod
    def general(
        cls,
        n_planes: int,
        x: float,
        f: Callable[[np.ndarray], np.ndarray],
        g: Callable[[np.ndarray], np.ndarray],
        *,
        df: Callable[[np.ndarray], np.ndarray] | None = None,
        dg: Callable[[np.ndarray], np.ndarray] | None = None,
        log_f: Callable[[np.ndarray], np.ndarray] | None = None,
        log_g: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> Model:
        """Paper Eq. (16) with user-supplied vectorised ``f`` (activity) and ``g`` (mobility).

        Checked on a 1001-point grid of [0, 1]: finite values, ``f >= 0`` non-decreasing with
        ``f(0) = 0`` and ``f(1) > 0``; ``g >= 0`` non-increasing with ``g(0) > 0`` and
        ``g(1) = 0`` (so that no plane fills beyond capacity).  ``df`` and ``dg`` are the
        exact derivatives; without them the Jacobian uses finite differences.  ``log_f`` and
        ``log_g`` are exact logarithms (for the entropy, the functional and the stationary
        profiles); without them values below 1e-300 are re-evaluated in extended precision
        (:class:`kinetic.UserFunction`).
        """
        n_planes = _validate.integer("n_planes", n_planes, minimum=2)
        x = _validate.real("x", x, low=0.0, high=1.0)
        f_fun = UserFunction(f, df, "f", log_f)
        g_fun = UserFunction(g, dg, "g", log_g)
        grain = Species("grain", 1.0, x, f_fun, g_fun)
        params = {
            "n_planes": n_planes,
            "x": x,
            "f": f_fun.describe()["fn"],
            "g": g_fun.describe()["fn"],
        }
        return cls(n_planes, (grain,), "general", MappingProxyType(params))

    @classmethod
    def from_description(
        cls, description: Mapping, *, functions: Mapping[str, Callable] | None = None
    ) -> Model:
        """The model that :meth:`describe` described (a result's ``metadata["model"]``).

        Monodisperse and bidisperse models are rebuilt from their parameters.  A general
        model's ``f`` and ``g`` are recorded by name and content digest only: pass them again
        as ``functions={"f": f, "g": g}`` (with ``"df"``, ``"dg"``, ``"log_f"``, ``"log_g"``
        where the original had them).  Functions whose digests differ from the recorded
        ones are used with a :class:`UserWarning` saying so.

        Raises
        ------
        ValueError
            A general model without ``functions``, a hand-built model (its species are not
            recorded in full), or a description the rebuilt model does not reproduce.
        """
        import warnings

        if not isinstance(description, Mapping) or not isinstance(description.get("kind"), str):
            raise ValueError(
                "description must be a mapping with a 'kind' (Model.describe(), a result's "
                f"metadata['model']), got {description!r}"
            )
        kind = description["kind"]
        if kind == "monodisperse":
            model = cls.monodisperse(
                description["n_planes"], description["x"], description["alpha"],
                description["d0"],
            )  # fmt: skip
        elif kind == "bidisperse":
            x_small, x_big = description["x"]
            model = cls.bidisperse(description["n_planes"], x_small, description["alpha"], x_big)
        elif kind == "general":
            if functions is None:
                raise ValueError(
                    f"functions: this general model's user functions f = {description.get('f')!r}"
                    f" and g = {description.get('g')!r} are recorded by name and digest only; "
                    "pass them again, functions={'f': f, 'g': g} (and 'df', 'dg', 'log_f', "
                    "'log_g' where the original had them)"
                )
            allowed = {"f", "g", "df", "dg", "log_f", "log_g"}
            unknown = set(functions) - allowed
            if unknown or not {"f", "g"} <= set(functions):
                raise ValueError(
                    f"functions must have the keys 'f' and 'g' and only {sorted(allowed)}, got "
                    f"{sorted(functions)}"
                )
            model = cls.general(description["n_planes"], description["x"], **functions)
            rebuilt = model.describe()
            for role in ("f", "g"):
                recorded = description.get(f"{role}_digest")
                if recorded is not None and rebuilt.get(f"{role}_digest") != recorded:
                    warnings.warn(
                        f"functions[{role!r}] differs from the {role} the model was recorded "
                        f"with (digest {rebuilt.get(f'{role}_digest')} != {recorded}): the "
                        "rebuilt model may not be the one the result was computed with",
                        UserWarning,
                        stacklevel=2,
                    )
            return model
        else:
            raise ValueError(
                f"description: a {kind!r} model cannot be rebuilt from its description (its "
                "species are not recorded in full); pass the model itself"
            )
        rebuilt, given = _plain_description(model.describe()), _plain_description(description)
        if any(rebuilt.get(key) != value for key, value in given.items()):
            raise ValueError(
                f"description: the rebuilt {kind} model is described as {model.describe()}, "
                f"not {dict(description)}"
            )
        return model

    # ---------------------------------------------------------------- structure
    @property
    def n_species(self) -> int:
        return len(self.species)

    @property
    def species_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.species)

    @property
    def sizes(self) -> np.ndarray:
        return np.array([s.size for s in self.species])

    @property
    def x(self) -> np.ndarray:
        """Gravity ratio per species, shape (n_species,)."""
        return np.array([s.x for s in self.species])

    @property
    def gamma(self) -> np.ndarray:
        return np.array([s.gamma for s in self.species])

    def with_x(self, x: float | np.ndarray) -> Model:
        """The same model with gravity ratio(s) ``x`` (a scalar applies to every species)."""
        xs = np.broadcast_to(np.asarray(x, dtype=float), (self.n_species,))
        for value in xs:
            _validate.real("x", float(value), low=0.0, high=1.0)
        species = tuple(replace(s, x=float(v)) for s, v in zip(self.species, xs, strict=True))
        parameters = dict(self.parameters)  # the constructors' record of x, kept in step
        if "x" in parameters:
            parameters["x"] = float(xs[0])
        if "x_big" in parameters and self.n_species == 2:
            parameters["x_big"] = float(xs[1])
        return replace(self, species=species, parameters=MappingProxyType(parameters))

    def describe(self) -> dict:
        """Model parameters for run metadata (JSON-serialisable).

        User functions (:class:`~kinetic.UserFunction`) are also described by their content:
        ``f_digest`` and ``g_digest`` (one species; a list over species otherwise, None for
        built-in functions) are SHA-256 digests of each function's code and captured values
        (:meth:`kinetic.UserFunction.identity`; None for one that cannot be identified), so
        two lambdas are told apart.
        """
        out = {
            "kind": self.kind,
            **dict(self.parameters),
            "x": [float(s.x) for s in self.species] if self.n_species > 1 else self.species[0].x,
            "species": list(self.species_names),
        }
        for role, attribute in (("f", "activity"), ("g", "mobility")):
            functions = [getattr(s, attribute) for s in self.species]
            if any(isinstance(fun, UserFunction) for fun in functions):
                digests = [
                    fun.describe()["digest"] if isinstance(fun, UserFunction) else None
                    for fun in functions
                ]
                out[f"{role}_digest"] = digests[0] if self.n_species == 1 else digests
        return out

    # ---------------------------------------------------------------- state handling
    def as_density(self, density: object, name: str = "initial") -> np.ndarray:
        """Validate a density array and return it with shape ``(n_species, n_planes)``.

        A 1-D array is accepted for a one-species model.  Densities must be finite, >= 0, and
        the occupied volume fraction of every plane must not exceed 1.
        """
        arr = self.column_shaped(np.array(density, dtype=float), name)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (no NaN or inf)")
        if np.any(arr < 0):
            raise ValueError(f"{name} must be >= 0 on every plane")
        volume = self.volume_fraction(arr)
        if np.any(volume > 1.0 + 1e-12):
            k = int(np.argmax(volume))
            raise ValueError(
                f"{name}: occupied volume fraction must be in [0, 1] on every plane, "
                f"plane {k} has {volume[k]:.6g}"
            )
        return arr

    def column_shaped(self, values: np.ndarray, name: str) -> np.ndarray:
        """``values`` (densities or grain counts) with shape ``(n_species, n_planes)``: a 1-D
        array of a one-species model gains its species axis; any other shape raises
        ``ValueError`` naming ``name`` and the shape expected."""
        shaped = values[None, :] if values.ndim == 1 and self.n_species == 1 else values
        if shaped.shape != (self.n_species, self.n_planes):
            raise ValueError(
                f"{name} must have shape (n_species, n_planes) = "
                f"({self.n_species}, {self.n_planes}), got {values.shape}"
            )
        return shaped

    def volume_fraction(self, density: np.ndarray) -> np.ndarray:
        """``u_k = sum_i s_i rho^i_k``; species on axis -2."""
        density = np.asarray(density, dtype=float)
        return np.tensordot(self.sizes, density, axes=([0], [density.ndim - 2]))

    # ---------------------------------------------------------------- kinetics
    def currents(
        self, density: np.ndarray, x: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Up and down currents ``(A, B)`` across the K-1 bonds, each shape ``(..., S, K-1)``."""
        density = np.asarray(density, dtype=float)
        xs = self.x if x is None else np.broadcast_to(np.asarray(x, float), (self.n_species,))
        p_up = xs / (1.0 + xs)
        p_down = 1.0 / (1.0 + xs)
        u = self.volume_fraction(density)
        up, down = [], []
        for i, sp in enumerate(self.species):
            act = sp.activity(density[..., i, :])
            mob = sp.mobility(u)
            up.append(p_up[i] * act[..., :-1] * mob[..., 1:])
            down.append(p_down[i] * act[..., 1:] * mob[..., :-1])
        return np.stack(up, axis=-2), np.stack(down, axis=-2)

    def rate_of_change(self, density: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
        """Right-hand side of the master equation, same shape as ``density``."""
        up, down = self.currents(density, x)
        net = up - down
        out = np.zeros(np.shape(density))
        out[..., :-1] -= net
        out[..., 1:] += net
        return out

    def log_ratio(self, density: np.ndarray) -> np.ndarray:
        """``S'_i = log(g_i(u)/f_i(rho_i))`` per species and plane (shape of ``density``)."""
        density = np.asarray(density, dtype=float)
        u = self.volume_fraction(density)
        out = np.empty(density.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, sp in enumerate(self.species):
                out[..., i, :] = sp.mobility.log(u) - sp.activity.log(density[..., i, :])
        return out

    def entropy(self, density: np.ndarray) -> np.ndarray:
        """Entropy S of every plane (paper Eqs. (4), (11), (17)), shape (..., K).

        One species: ``S(rho) = int_0^rho log(g/f)``, in closed form for the built-in functions
        and by quadrature otherwise.  Several species (identity activities, mobilities
        ``g_i = g_i(0) h^{s_i}``, checked at construction):

            S = sum_i [rho^i log g_i(0) - rho^i log rho^i + rho^i] + int_0^u log h,

        so that ``dS/drho^i = log(g_i(u)/rho^i)``; ``int_0^u log h`` is closed-form for
        frustrated mobilities (this is paper Eq. (11) for the bidisperse model) and a quadrature
        of ``log(g_0(v)/g_0(0))/s_0`` otherwise.
        """
        density = np.asarray(density, dtype=float)
        if self.n_species == 1:
            sp = self.species[0]
            if isinstance(sp.activity, Identity) and isinstance(sp.mobility, FrustratedMobility):
                mob = sp.mobility
                return frustrated_entropy(density[..., 0, :], mob.d0, mob.alpha, mob.power)
            return self._cached_entropy()(density[..., 0, :])
        rho = np.clip(density, 0.0, None)
        log_g0 = np.array([float(s.mobility.log(np.zeros(1))[0]) for s in self.species])
        grains = np.einsum("i,...ik->...k", log_g0, rho) - np.sum(xlogy(rho, rho) - rho, axis=-2)
        return grains + self._cached_entropy()(np.clip(self.volume_fraction(rho), 0.0, 1.0))

    def _cached_entropy(self) -> Callable[[np.ndarray], np.ndarray]:
        """One species: ``rho -> int_0^rho log(g/f)``; several: ``u -> int_0^u log h``."""
        if self._entropy is not None:
            return self._entropy
        first = self.species[0]
        mobs = [s.mobility for s in self.species]
        if self.n_species == 1:

            def log_ratio(s):
                with np.errstate(divide="ignore"):
                    return first.mobility.log(s) - first.activity.log(s)

            entropy = QuadratureEntropy(log_ratio)
        elif all(isinstance(m, FrustratedMobility) for m in mobs):
            power, alpha = first.mobility.power / first.size, first.mobility.alpha / first.size
            entropy = functools.partial(frustrated_volume_entropy, power=power, alpha=alpha)
        else:
            log_g0 = float(first.mobility.log(np.zeros(1))[0])

            def log_h(v):
                with np.errstate(divide="ignore"):
                    return (first.mobility.log(v) - log_g0) / first.size

            entropy = QuadratureEntropy(log_h)
        object.__setattr__(self, "_entropy", entropy)
        return entropy


def _check_species(species: Species, label: str) -> None:
    """What a hand-built species needs (the constructors build valid ones)."""
    _validate.real(f"size{label}", species.size, low=1.0)
    _validate.real(f"x{label}", species.x, low=0.0, high=1.0)
    act, mob = species.activity, species.mobility
    if not isinstance(act, Identity | UserFunction):
        raise ValueError(
            f"activity{label} must be kinetic.Identity or a kinetic.UserFunction (wrap a "
            f"callable in UserFunction), got {type(act).__name__}"
        )
    if not isinstance(mob, FrustratedMobility | UserFunction):
        raise ValueError(
            f"mobility{label} must be kinetic.FrustratedMobility or a kinetic.UserFunction "
            f"(wrap a callable in UserFunction), got {type(mob).__name__}"
        )
    if isinstance(mob, FrustratedMobility):
        _validate.real(f"mobility d0{label}", mob.d0, low=0.0, low_open=True)
        _validate.real(f"mobility alpha{label}", mob.alpha, low=0.0)
        _validate.real(f"mobility power{label}", mob.power, low=0.0)
    for role, fun in (("f", act), ("g", mob)):
        if isinstance(fun, UserFunction):
            _check_user_function(fun, role, label)


#: relative tolerance of the entropy condition g_i = g_i(0) h^{s_i} on the grid
_ENTROPY_CONDITION_TOL = 1e-8


def _check_several_species(species: tuple[Species, ...]) -> None:
    for sp_ in species:
        if not isinstance(sp_.activity, Identity):
            raise ValueError(
                f"activity of species {sp_.name!r} must be kinetic.Identity: a model of several "
                f"species needs f_i(rho) = rho (one clock per grain), for which its stationary "
                f"states rho^i_k = c_i x_i^k g_i(u_k) and its entropy are known; a user "
                f"activity is supported for one species (Model.general)"
            )
    grid = np.linspace(0.0, 1.0, 1001)[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        shapes = [(s.mobility.log(grid) - s.mobility.log(np.zeros(1))[0]) / s.size for s in species]
        for sp_, shape in zip(species[1:], shapes[1:], strict=True):
            both_inf = np.isneginf(shape) & np.isneginf(shapes[0])
            gap = np.where(both_inf, 0.0, np.abs(shape - shapes[0]))
            bad = ~(gap <= _ENTROPY_CONDITION_TOL * (1.0 + np.abs(shapes[0])))
            if np.any(bad):
                u = float(grid[np.argmax(bad)])
                raise ValueError(
                    f"mobility of species {sp_.name!r} must be g(u) = g(0) h(u)^size with the "
                    f"h of species {species[0].name!r} (log(g_i/g_i(0))/s_i the same for every "
                    f"species; the physics notes: D^b = (D^s)^alpha): otherwise the model has no "
                    f"entropy and no Lyapunov functional; it differs at u = {u:.3g}"
                )


def _check_user_function(fun: UserFunction, role: str, label: str = "") -> None:
    """Activity (``role = "f"``) or mobility (``"g"``) checks on a 1001-point grid of [0, 1]."""
    name = f"{role}{label}"
    grid = np.linspace(0.0, 1.0, 1001)
    try:
        values = np.asarray(fun(grid), dtype=float)
    except Exception as exc:  # a user function that cannot take an array
        raise ValueError(f"{name} must be a vectorised function of a NumPy array: {exc}") from exc
    if values.shape != grid.shape or not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must return finite values of the same shape on [0, 1]")
    if np.any(values < 0):
        raise ValueError(f"{name} must be >= 0 on [0, 1]")
    tol = 1e-12 * max(1.0, float(np.max(values)))
    if role == "f":
        if np.any(np.diff(values) < -tol):
            raise ValueError(
                f"{name} must be non-decreasing on [0, 1] (activity grows with density)"
            )
        if abs(values[0]) > tol or values[-1] <= 0:
            raise ValueError(
                f"{name} must satisfy f(0) = 0 (an empty plane sends nothing) and f(1) > 0"
            )
    else:
        if np.any(np.diff(values) > tol):
            raise ValueError(
                f"{name} must be non-increasing on [0, 1] (mobility falls with density)"
            )
        if abs(values[-1]) > tol or values[0] <= 0:
            raise ValueError(
                f"{name} must satisfy g(1) = 0 (a full plane accepts nothing) and g(0) > 0"
            )


def _plain_description(description: Mapping) -> dict:
    """A description with tuples as lists (a description read back from JSON has lists)."""

    def plain(value):
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        return value

    return plain(description)
