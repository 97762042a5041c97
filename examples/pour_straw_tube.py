"""Pour about 1 000 rice-straw clumps (5 000 spheres) into a steel tube and let them settle.

    python examples/pour_straw_tube.py [--n-straws 1000] [--threads 2] [--vtk DIR]

A backend-neutral scene written by hand: the straw template from the rice-straw material
(10 mm x 5.5 mm cylinder as 5 overlapping spheres, mass and inertia of the real cylinder),
a tube of 100 mm inner diameter standing on a steel floor, a seeded random fill of a tall
region inside the tube, and one stage that ends when the bed is at rest.  Open the VTK
series (``particles.pvd``, ``walls.pvd``) in ParaView with ``--vtk``.
"""

from __future__ import annotations

import argparse

import numpy as np

from backends import get_backend
from backends.scene import AtRest, CylinderRegion, CylinderWall, Fill, PlaneWall, Record, Scene, Stage
from doe_straw.materials import default_parameters, rice_straw


def pour_scene(n_straws: int = 1000, vtk_dir: str | None = None) -> Scene:
    material = rice_straw()
    params = default_parameters(material)
    straw = material.particle_template("straw")
    radius_m = 0.05
    # loose insertion region: 12 % solid fraction inside the tube, as tall as that needs
    height_m = n_straws * straw.volume_m3 / (0.12 * np.pi * (radius_m - 0.5e-3) ** 2)
    walls = [
        PlaneWall("floor", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        CylinderWall("tube", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), radius_m, height_m + 0.02),
    ]
    return Scene(
        materials=material.materials,
        contacts=params.contacts(),
        templates={"straw": straw},
        walls=walls,
        fills=[Fill("straw", n_straws, CylinderRegion((0.0, 0.0), radius_m - 0.5e-3, 0.0, height_m), seed=1)],
        stages=[Stage("pour", duration_s=3.0, stop=AtRest(1e-9 * n_straws, min_time_s=0.3))],
        domain_lo_m=(-0.2, -0.2, -0.05), domain_hi_m=(0.2, 0.2, height_m + 0.2),
        record=Record(interval_s=0.1, vtk_dir=vtk_dir, vtk_interval_s=0.05 if vtk_dir else None),
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-straws", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--vtk", default=None, help="directory for ParaView files")
    args = ap.parse_args(argv)
    scene = pour_scene(args.n_straws, args.vtk)
    result = get_backend("numba", threads=args.threads).run(scene)
    d = result.diagnostics
    centres, radii, _ = result.sphere_positions_m(scene.templates)
    print(f"{d.n_bodies} straws ({d.n_spheres} spheres), {d.steps} steps of {d.timestep_s:.3g} s, "
          f"{d.simulated_time_s:.3f} s simulated in {d.wall_time_s:.1f} s wall; at rest: {d.at_rest}")
    print(f"settled bed: top of the highest sphere {1e3 * float(np.max(centres[:, 2] + radii)):.1f} mm, "
          f"mean sphere height {1e3 * float(np.mean(centres[:, 2])):.1f} mm, "
          f"{d.steps * d.n_spheres / max(d.wall_time_s, 1e-9) / 1e6:.2f} M sphere-steps/s")


if __name__ == "__main__":
    main()
