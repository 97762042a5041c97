"""``doe-straw simulate`` (run one virtual test) and ``doe-straw tests`` (list them).

JSON of ``simulate --json``::

    {"test": "drop", "backend": "numba",
     "backend_options": {"contact_model": "liggghts-cdt"},    # as given (--backend-option, --threads)
     "backend_version": "numba-engine 3 (numba 0.68.1; contact model liggghts-cdt r1)",
     "contact_model": "liggghts-cdt",                          # numba only: the preset that ran
     "indices": {"rebound_height_mm": 9.2, ...},
     "diagnostics": {"simulated_time_s": .., "steps": .., "wall_time_s": .., "at_rest": ..,
                     "timestep_s": .., "n_bodies": .., "n_spheres": .., ...},
     "parameters": {"straw-steel.restitution": 0.357, ...},
     "options": {"release_height_mm": 70.0, ...}}

JSON of ``tests --json``: a list of ``{"name", "summary", "indices", "options": [{"name",
"default", "doc"}]}``.
"""

from __future__ import annotations

import contextlib
import json

from ..errors import ConfigError


def _pairs(items, what: str) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"{what} {item!r}: expected KEY=VALUE.")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def backend_options(items, threads: int | None = None, backend: str = "numba") -> dict:
    """Backend options from repeated ``--backend-option NAME=VALUE`` (values are YAML scalars,
    ``yaml.safe_load``: ``4`` is an int, ``true`` a bool, ``liggghts-cdt`` a string) and
    ``--threads`` (shorthand for ``threads=N``, numba only; both with different values is an error)."""
    import yaml

    opts = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--backend-option {item!r}: expected NAME=VALUE.")
        k, v = (x.strip() for x in item.split("=", 1))
        if not k:
            raise ConfigError(f"--backend-option {item!r}: the option name is empty.")
        if k in opts:
            raise ConfigError(f"--backend-option {k} is given twice ({opts[k]!r} and {v!r}).")
        try:
            val = yaml.safe_load(v) if v else None
        except yaml.YAMLError as exc:
            raise ConfigError(f"--backend-option {item!r}: the value is not a YAML scalar "
                              f"({' '.join(str(exc).split())}).") from None
        if isinstance(val, (dict, list)):
            raise ConfigError(f"--backend-option {item!r}: the value must be a scalar (number, true/false, "
                              f"text); got a {type(val).__name__}.")
        opts[k] = val
    if threads is not None:
        if backend != "numba":
            raise ConfigError("--threads applies to the numba backend only.")
        if "threads" in opts and opts["threads"] != threads:
            raise ConfigError(f"--threads {threads} and --backend-option threads={opts['threads']!r} disagree; "
                              f"give one of them.")
        opts["threads"] = threads
    return opts


def _compile_guard(backend: str):
    """The numba engine's first-compile notice and lock (:mod:`backends.numba_engine.compile_cache`)."""
    if backend != "numba":
        return contextlib.nullcontext()
    from backends.numba_engine import compile_guard

    return compile_guard()


def _run_simulate(args) -> int:
    from ..campaign.runner import make_backend
    from ..materials import MaterialDef
    from ..virtual import get_test

    test = get_test(args.test)
    material = MaterialDef.from_file(args.material) if args.material else None
    params = _pairs(args.param, "--param")
    options = _pairs(args.option, "--option")
    backend_opts = backend_options(args.backend_option, args.threads, args.backend)
    backend = make_backend(args.backend, backend_opts)
    with _compile_guard(args.backend):
        if args.vtk:
            outcome = _run_with_vtk(test, backend, material, params, options, args.vtk)
        else:
            outcome = test.run(backend, material=material, params=params, options=options,
                               progress=False if args.json else None)
    model = getattr(backend, "contact_model", None) if args.backend == "numba" else None
    if args.json:
        out = outcome.to_dict()
        out["backend_options"] = backend_opts
        out["backend_version"] = str(backend.version())
        if model is not None:
            out["contact_model"] = model
        print(json.dumps(out, indent=2))
    else:
        shown = f", contact model {model}" if model is not None else ""
        print(f"{outcome.test} on {outcome.backend} ({backend.version()}{shown}):")
        for k, v in outcome.indices.items():
            print(f"  {k:28s} {v:.6g}")
        d = outcome.diagnostics
        print(f"  simulated {d.get('simulated_time_s', float('nan')):.4g} s in {d.get('steps', 0)} steps, "
              f"wall {d.get('wall_time_s', float('nan')):.3g} s, at rest: {d.get('at_rest')}")
    return 0


def _run_with_vtk(test, backend, material, params, options, directory):
    import dataclasses

    from ..materials import rice_straw

    material = material or rice_straw()
    scene = test.scene(material, params, options)
    interval = scene.record.interval_s or scene.duration_s / 100.0
    scene.record = dataclasses.replace(scene.record, vtk_dir=str(directory), vtk_interval_s=interval)
    result = backend.run(scene)
    opts = test.resolve_options(options)
    from ..virtual.base import TestOutcome

    return TestOutcome(test.name, backend.name, test.analyse(scene, result, opts), result.diagnostics.to_dict(),
                       scene.meta["parameters"], opts, scene, result)


def _run_tests(args) -> int:
    from ..virtual import list_tests

    tests = list_tests()
    if args.json:
        print(json.dumps([{"name": t.name, "summary": t.summary, "indices": list(t.indices),
                           "options": [{"name": o.name, "default": o.default, "doc": o.doc} for o in t.all_options()]}
                          for t in tests], indent=2))
        return 0
    for t in tests:
        print(f"{t.name}: {t.summary}")
        print(f"  indices: {', '.join(t.indices)}")
        for o in t.all_options():
            print(f"  --option {o.name + '=' + str(o.default):34s} {o.doc}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("simulate", help="run one virtual test on a backend",
                              description="Run one virtual bench test and print its macro indices.")
    p.add_argument("test", help="drop, pipe-collision, pair-collision, inclined-plate, slope, "
                                "lifting-cylinder, side-plate")
    p.add_argument("--backend", default="numba", choices=("numba", "mock", "liggghts"))
    p.add_argument("--param", action="append", metavar="PAIR.NAME=VALUE",
                   help="contact parameter, e.g. straw-steel.restitution=0.357 (repeatable)")
    p.add_argument("--option", action="append", metavar="NAME=VALUE",
                   help="test option, e.g. release_height_mm=70 (repeatable; see 'doe-straw tests')")
    p.add_argument("--material", metavar="YAML", help="material file (default: rice straw on Q235 steel)")
    p.add_argument("--threads", type=int, help="numba threads (shorthand for --backend-option threads=N)")
    p.add_argument("--backend-option", action="append", metavar="NAME=VALUE",
                   help="backend constructor option, the value a YAML scalar, e.g. contact_model=liggghts-cdt "
                        "or rolling_model=epsd2 (repeatable; see docs/cli.md)")
    p.add_argument("--vtk", metavar="DIR", help="write ParaView VTK files of the run to DIR")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_run_simulate)

    q = subparsers.add_parser("tests", help="list the virtual tests, their options and defaults")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_run_tests)
