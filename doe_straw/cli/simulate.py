"""``doe-straw simulate`` (run one virtual test) and ``doe-straw tests`` (list them).

JSON of ``simulate --json``::

    {"test": "drop", "backend": "numba",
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


def _compile_guard(backend: str):
    """The numba engine's first-compile notice and lock (:mod:`backends.numba_engine.compile_cache`)."""
    if backend != "numba":
        return contextlib.nullcontext()
    from backends.numba_engine import compile_guard

    return compile_guard()


def _run_simulate(args) -> int:
    from backends import get_backend

    from ..materials import MaterialDef
    from ..virtual import get_test

    test = get_test(args.test)
    material = MaterialDef.from_file(args.material) if args.material else None
    params = _pairs(args.param, "--param")
    options = _pairs(args.option, "--option")
    backend_opts = {}
    if args.threads is not None:
        if args.backend != "numba":
            raise ConfigError("--threads applies to the numba backend only.")
        backend_opts["threads"] = args.threads
    backend = get_backend(args.backend, **backend_opts)
    with _compile_guard(args.backend):
        if args.vtk:
            outcome = _run_with_vtk(test, backend, material, params, options, args.vtk)
        else:
            outcome = test.run(backend, material=material, params=params, options=options,
                               progress=False if args.json else None)
    if args.json:
        print(json.dumps(outcome.to_dict(), indent=2))
    else:
        print(f"{outcome.test} on {outcome.backend}:")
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
    p.add_argument("--threads", type=int, help="numba threads")
    p.add_argument("--vtk", metavar="DIR", help="write ParaView VTK files of the run to DIR")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_run_simulate)

    q = subparsers.add_parser("tests", help="list the virtual tests, their options and defaults")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_run_tests)
