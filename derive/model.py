"""The frozen ``Model``: named states, inputs, parameters, outputs and their expressions.

A ``Model`` is the only thing the derivation hands to the backends. It is immutable; later
options (motor lag, battery, sensors) build a new ``Model`` from an existing one with
:meth:`Model.extend` instead of touching the base derivation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import sympy as sp

__all__ = ["QUATERNION_MIN_NORM2", "Model", "Quantity", "short_number", "symbol"]

#: Integrators renormalize a unit quaternion after each step where its squared norm exceeds this
#: (|q| > 1e-6), and leave it as it is below (no attitude can be read from it) or where it is NaN.
#: The floor bounds 1/|q|, the factor of the renormalization's derivative in the step's Jacobians,
#: so that a static analyser can prove those finite (README, "Proof of no run-time errors").
QUATERNION_MIN_NORM2 = 1e-12


@dataclass(frozen=True)
class Quantity:
    """A named scalar: a state, input, parameter, output or intermediate.

    ``name`` is the code identifier (also the SymPy symbol name); ``latex`` is how documents show it.
    """

    name: str
    unit: str
    description: str
    latex: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"quantity name {self.name!r} is not an identifier")

    @property
    def symbol(self) -> sp.Symbol:
        """The SymPy symbol (real) standing for this quantity."""
        return symbol(self.name)

    @property
    def tex(self) -> str:
        return self.latex or self.name


def symbol(name: str) -> sp.Symbol:
    """The real SymPy symbol every model uses for ``name`` (the same as ``Quantity(name, ...).symbol``)."""
    return sp.Symbol(name, real=True)


def short_number(value: float | sp.Expr) -> str:
    """A number as documents write it: ``1e-6``, ``0.5``, ``9.81`` (``%g`` without exponent padding)."""
    mantissa, _, exponent = f"{float(value):g}".partition("e")
    return f"{mantissa}e{int(exponent)}" if exponent else mantissa


def _column(exprs) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(len(exprs), 1, list(exprs))


@dataclass(frozen=True)
class Model:
    """A plant ``x' = rhs(x, u, p)`` with outputs ``y = outputs_eq(x, u, p)``.

    Attributes
    ----------
    name : ``<variant>_<layout>``, the prefix of every generated symbol.
    summary, attitude, layout_text : one line each for documents and generated files: what the
        model is, how it represents attitude, where its rotors are.
    rhs : state derivative in terms of x, u, p only.
    intermediates : named sub-expressions (U1..U4, Omega_r) for documents; ``rhs_compact`` is the
        same derivative written with them, ``rhs`` has them substituted.
    generalized : the generalized inputs U1..U4 (thrust, roll and pitch torque / l, yaw torque).
    mixer_matrix : 4 x N, U = mixer_matrix * [Omega_1^2 .. Omega_N^2] (parameters only).
    allocation : N x 4, squared rotor speeds from desired U (the inverse mixer).
    rotor_speeds : the N rotor speeds (rad/s) as expressions of x and u (the inputs, in the base models;
        states, when the rotors are dynamic).
    rotor_commands : the N commanded rotor speeds (rad/s) as expressions of u, which the mixer and
        the allocation work in (the inputs, in the base models; the commands of a motor lag); None
        when the inputs are no rotor speeds (duty cycles of a DC motor).
    rotation : the body-to-world rotation the translational rows turn the thrust with (3 x 3 in x).
    unit_quaternion : indices of states forming a unit quaternion (renormalized by integrators).
    cos_theta_guard : the smallest |cos(theta)| the model divides by (see ``frames``), or None
        when it does not divide by cos(theta).
    inertia : the 3 x 3 body inertia tensor Euler's equation is written with (parameters only): the
        diagonal ``diag(Ixx, Iyy, Izz)``, or the full symmetric tensor of a geometry model.
    rotor_momentum : the rotors' angular momentum in the body frame, h (3 x 1, in x, u and p):
        ``Jr sum dir_i Omega_i a_i``, so ``-Jr Omega_r e3`` where every rotor thrusts up.
    rotor_positions : 3 x N hub positions in the body frame (m, parameters or numbers).
    effectiveness : 6 x N, the rotors' force and moment in body FRD, rows Fx, Fy, Fz, Mx, My, Mz, per
        unit Omega_i^2 (parameters only): ``[F; M] = effectiveness * [Omega_1^2 .. Omega_N^2]``.
    """

    name: str
    variant: str
    layout: str
    summary: str
    attitude: str
    layout_text: str
    states: tuple[Quantity, ...]
    inputs: tuple[Quantity, ...]
    params: tuple[Quantity, ...]
    rhs_compact: sp.ImmutableMatrix
    intermediates: tuple[tuple[Quantity, sp.Expr], ...]
    generalized: tuple[Quantity, ...]
    mixer_matrix: sp.ImmutableMatrix
    allocation: sp.ImmutableMatrix
    rotor_speeds: sp.ImmutableMatrix
    assumptions: tuple[str, ...]
    outputs: tuple[Quantity, ...] = ()
    outputs_eq: sp.ImmutableMatrix = field(default_factory=lambda: sp.ImmutableMatrix(0, 1, []))
    unit_quaternion: tuple[int, ...] = ()
    cos_theta_guard: sp.Expr | None = None
    rotor_commands: sp.ImmutableMatrix | None = None
    rotation: sp.ImmutableMatrix | None = None
    inertia: sp.ImmutableMatrix | None = None
    rotor_momentum: sp.ImmutableMatrix | None = None
    rotor_positions: sp.ImmutableMatrix | None = None
    effectiveness: sp.ImmutableMatrix | None = None
    rhs: sp.ImmutableMatrix = field(init=False, compare=False)

    def __post_init__(self) -> None:
        subs = {q.symbol: e for q, e in self.intermediates}
        object.__setattr__(self, "rhs", sp.ImmutableMatrix(self.rhs_compact.xreplace(subs)))
        names = [q.name for q in self.states + self.inputs + self.params + self.outputs]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"{self.name}: names used twice: {duplicates}")
        if self.rhs.shape != (len(self.states), 1):
            raise ValueError(f"{self.name}: rhs has shape {self.rhs.shape}, expected ({self.nx}, 1)")
        if self.outputs_eq.shape != (len(self.outputs), 1):
            raise ValueError(f"{self.name}: outputs_eq shape does not match {len(self.outputs)} outputs")
        known = set(self.x) | set(self.u) | set(self.p)
        used = self.rhs.free_symbols | self.outputs_eq.free_symbols | self.rotor_speeds.free_symbols
        for what in ("inertia", "rotor_positions", "effectiveness"):
            matrix = getattr(self, what)
            if matrix is not None and matrix.free_symbols - set(self.p):
                raise ValueError(f"{self.name}: the {what.replace('_', ' ')} must be an expression of p only")
        if self.rotor_momentum is not None:
            used |= self.rotor_momentum.free_symbols
        if self.rotor_commands is not None:
            if self.rotor_commands.free_symbols - set(self.u) - set(self.p):
                raise ValueError(f"{self.name}: rotor commands must be expressions of u and p only")
            used |= self.rotor_commands.free_symbols
        stray = used - known
        if stray:
            raise ValueError(f"{self.name}: expressions use undeclared symbols {sorted(map(str, stray))}")

    # -- layouts, declared once in the tuples above ------------------------------------------
    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)

    @property
    def npar(self) -> int:
        return len(self.params)

    @property
    def ny(self) -> int:
        return len(self.outputs)

    @property
    def x(self) -> sp.ImmutableMatrix:
        return _column([q.symbol for q in self.states])

    @property
    def u(self) -> sp.ImmutableMatrix:
        return _column([q.symbol for q in self.inputs])

    @property
    def p(self) -> sp.ImmutableMatrix:
        return _column([q.symbol for q in self.params])

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.states)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.inputs)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.params)

    def index(self, name: str) -> int:
        """Position of a state by name."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise KeyError(f"{self.name} has no state {name!r}; states are {self.state_names}") from None

    def intermediate(self, name: str) -> sp.Expr:
        """The expression of a named intermediate (``U1``..``U4``, ``Omega_r``) in x, u, p."""
        for q, e in self.intermediates:
            if q.name == name:
                return e
        raise KeyError(f"{self.name} has no intermediate {name!r}; there are {[q.name for q, _ in self.intermediates]}")

    def indices(self, *names: str) -> list[int]:
        """Positions of several states by name, in the order given."""
        return [self.index(n) for n in names]

    @property
    def rate_names(self) -> tuple[str, ...]:
        """The states Euler's equation is written for: the body rates p, q, r, or the Euler-angle
        rates standing in for them (the near-hover models)."""
        return ("p", "q", "r") if self.has_states("p", "q", "r") else ("phi_dot", "theta_dot", "psi_dot")

    def state_column(self, *names: str) -> sp.Matrix:
        """The symbols of the states ``names`` as a column vector."""
        return sp.Matrix([self.x[self.index(n)] for n in names])

    def has_states(self, *names: str) -> bool:
        """True when every one of ``names`` is a state of this model."""
        return set(names) <= set(self.state_names)

    @property
    def euler_singular(self) -> bool:
        """True when the model divides by cos(theta) (guarded at :attr:`cos_theta_guard`)."""
        return self.cos_theta_guard is not None

    @property
    def nrotors(self) -> int:
        return len(self.rotor_speeds)

    @property
    def generalized_inputs(self) -> sp.ImmutableMatrix:
        """U1..U4 from the actual rotor speeds: ``mixer_matrix * Omega^2`` (in x when rotors are states)."""
        return sp.ImmutableMatrix(self.mixer_matrix * self.rotor_speeds.applyfunc(lambda w: w**2))

    @property
    def commanded_generalized_inputs(self) -> sp.ImmutableMatrix:
        """U1..U4 from the commanded rotor speeds (u): what the mixer function computes."""
        if self.rotor_commands is None:
            raise ValueError(f"{self.name}: the inputs are no rotor speeds, so there is no mixer of u")
        return sp.ImmutableMatrix(self.mixer_matrix * self.rotor_commands.applyfunc(lambda w: w**2))

    def input_index(self, name: str) -> int:
        """Position of an input by name."""
        try:
            return self.input_names.index(name)
        except ValueError:
            raise KeyError(f"{self.name} has no input {name!r}; inputs are {self.input_names}") from None

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.outputs)

    @property
    def latex_names(self) -> dict[sp.Symbol, str]:
        """Symbol -> LaTeX, for ``sympy.latex(..., symbol_names=...)``."""
        every = self.states + self.inputs + self.params + self.outputs
        every += tuple(q for q, _ in self.intermediates)
        return {q.symbol: q.tex for q in every}

    def extend(
        self,
        name: str,
        *,
        states: tuple[Quantity, ...] = (),
        rhs: tuple[sp.Expr, ...] = (),
        inputs: tuple[Quantity, ...] | None = None,
        input_subs: dict[sp.Symbol, sp.Expr] | None = None,
        params: tuple[Quantity, ...] = (),
        outputs: tuple[Quantity, ...] = (),
        outputs_eq: tuple[sp.Expr, ...] = (),
        assumptions: tuple[str, ...] = (),
        replaces: tuple[str, ...] = (),
        summary: str | None = None,
        add_rhs: dict[str, sp.Expr] | None = None,
        rotor_commands: sp.MatrixBase | None | str = "keep",
    ) -> Model:
        """A new model with states, parameters and outputs appended.

        ``inputs`` (if given) replaces the input vector; ``input_subs`` rewrites the old inputs
        in every existing expression, e.g. rotor speeds becoming motor states. ``add_rhs`` adds a
        term to the derivative of existing states by name (a force or torque that superposes on
        the ones already there). ``rotor_commands`` replaces the commanded rotor speeds (None: the
        inputs are no rotor speeds); by default they are kept while the inputs they are made of remain.
        ``replaces`` names assumptions of the base model that the new ones supersede (dropped). The base model is untouched.
        """
        if len(states) != len(rhs):
            raise ValueError(f"{name}: {len(states)} new states but {len(rhs)} right-hand sides")
        if len(outputs) != len(outputs_eq):
            raise ValueError(f"{name}: {len(outputs)} new outputs but {len(outputs_eq)} equations")
        subs = dict(input_subs or {})
        compact = list(self.rhs_compact.xreplace(subs)) + list(rhs)
        for state, term in (add_rhs or {}).items():
            compact[self.index(state)] += term
        if isinstance(rotor_commands, str):  # "keep": the old commands, while their inputs remain
            new_inputs = {q.symbol for q in (self.inputs if inputs is None else inputs)} | set(self.p)
            kept = self.rotor_commands is not None and self.rotor_commands.free_symbols <= new_inputs | {
                q.symbol for q in params
            }
            commands = self.rotor_commands if kept else None
        else:
            commands = rotor_commands
        return replace(
            self,
            name=name,
            summary=self.summary if summary is None else summary,
            states=self.states + tuple(states),
            inputs=self.inputs if inputs is None else tuple(inputs),
            params=self.params + tuple(params),
            rhs_compact=_column(compact),
            intermediates=tuple((q, sp.sympify(e).xreplace(subs)) for q, e in self.intermediates),
            rotor_speeds=sp.ImmutableMatrix(self.rotor_speeds.xreplace(subs)),
            outputs=self.outputs + tuple(outputs),
            outputs_eq=_column(list(self.outputs_eq.xreplace(subs)) + list(outputs_eq)),
            assumptions=tuple(a for a in self.assumptions if a not in replaces) + tuple(assumptions),
            rotor_commands=None if commands is None else sp.ImmutableMatrix(commands),
            rotation=None if self.rotation is None else sp.ImmutableMatrix(self.rotation.xreplace(subs)),
            rotor_momentum=None if self.rotor_momentum is None else sp.ImmutableMatrix(self.rotor_momentum.xreplace(subs)),
        )
