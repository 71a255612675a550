"""synth: STL with robust semantics, linear systems, Lipschitz bounds, Z3 oracles, and the
synthesizers of "Tunable Reactive Synthesis for Lipschitz-Bounded Systems with Temporal Logic
Specifications" (Vazquez-Chanlatte et al.).

This layer never imports gymnasium, highway_env or matplotlib.
"""

from .errors import (
    BoundsError,
    InputError,
    InputTypeError,
    InternalError,
    ProblemError,
    ProblemTypeError,
    ShapeError,
    SolverTimeout,
    SpecSyntaxError,
    SynthError,
    TraceError,
)
from .parser import parse
from .printer import to_text
from .stl import (
    FALSE,
    TRUE,
    Always,
    And,
    BoolConst,
    Eventually,
    F,
    Formula,
    G,
    Implies,
    Not,
    Or,
    Pred,
    U,
    Until,
    conj,
    disj,
    horizon,
    neg,
    nnf,
    pred,
    predicates,
    read_times,
    signals,
    var,
)

__version__ = "0.1.0"

__all__ = [
    "FALSE", "TRUE", "Always", "And", "BoolConst", "BoundsError", "InternalError", "Eventually",
    "F", "Formula", "G", "Implies", "InputError", "InputTypeError", "Not", "Or", "Pred",
    "ProblemError", "ProblemTypeError", "ShapeError",
    "SolverTimeout",
    "SpecSyntaxError", "SynthError", "TraceError", "U", "Until", "conj", "disj", "horizon", "neg",
    "nnf", "parse", "pred", "predicates", "read_times", "signals", "to_text", "var",
]

# The synthesis layer (imported last: it builds on everything above), and the robust
# semantics at package level, ``synth.robustness(phi, trace, t)`` and
# ``synth.robustness_trace(phi, trace)``: the function shadows the submodule's name here,
# ``from synth.robustness import ...`` still reaches the module. The exact check that shares no
# encoding with the search, ``synth.verify(problem, controls)`` and
# ``synth.satisfiable(problem, controls, phi)``, lives in ``synth.exact`` (no submodule is
# shadowed).
from .exact import satisfiable, verify, verify_affine, verify_affine_tree  # noqa: E402
from .oracles import verify_dominant, verify_tree  # noqa: E402
from .problem import Problem  # noqa: E402
from .results import (  # noqa: E402
    GAMES,
    METHODS,
    GameKind,
    Method,
    SolveOptions,
    SynthResult,
    Verdict,
)
from .robustness import robustness, robustness_trace  # noqa: E402
from .solve import solve  # noqa: E402
from .solvers.affine import AffineOptions, solve_affine, solve_affine_tree  # noqa: E402
from .solvers.affine_result import AffineStrategy  # noqa: E402
from .solvers.eps_cegis import EpsCegisOptions  # noqa: E402
from .solvers.memoryless import MemorylessOptions  # noqa: E402
from .solvers.reactive import ReactiveOptions  # noqa: E402

__all__ += ["GAMES", "METHODS", "AffineOptions", "AffineStrategy", "EpsCegisOptions",
            "GameKind", "MemorylessOptions", "Method",
            "Problem", "ReactiveOptions", "SolveOptions", "SynthResult", "Verdict", "robustness",
            "robustness_trace", "satisfiable", "solve", "solve_affine", "solve_affine_tree",
            "verify", "verify_affine", "verify_affine_tree", "verify_dominant", "verify_tree"]
