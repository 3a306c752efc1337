"""Visual geometry of the stage, generated with trimesh: one STL per part in ``assets/meshes`` (metres).

Sizes come from the paper where it gives them (48 mm stator, coil of mean diameter 30.5 mm with 480 turns
of 0.35 mm wire in four layers, flexure beams b = 4 mm, h = 0.4 mm, l = 22 mm, l1 = 18 mm) and are
assumed elsewhere (stated per part). The motion axis is +x; the head plate's back face is at x = 0.

``build_assets()`` writes the meshes (``twin assets build``); ``mover_mass()`` is a consistency check
of the geometry against the paper's 0.089 kg actual moving mass: volume x density of the moving parts.
It is reported, never used to tune the dynamics (those use the identified 0.085 kg).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from twin import resources

MM = 1e-3
DENSITY = {  # kg/m^3
    "aluminium 2A21": 2780.0,  # Sec. 2.1
    "aluminium 6061": 2700.0,  # Sec. 2.5 (assembly), 2.4 (bobbin)
    "carbon steel 1020": 7870.0,  # Sec. 2.4: case, back plate, center pole
    "NdFeB": 7500.0,  # Sec. 2.4: NdFeB42
    "copper coil": 8960.0 * 0.80,  # assumed: copper with a fill factor of 0.8 (hexagonal winding, enamel)
    "steel scale": 7850.0,  # assumed: stainless tape scale of the RGH240
}

COIL_MEAN_DIAMETER = 30.5 * MM  # Sec. 2.2
WIRE = 0.35 * MM  # Sec. 2.2
LAYERS = 4  # Sec. 2.2
COIL_LENGTH = 480 / LAYERS * WIRE  # 120 turns per layer side by side: 42 mm
COIL_RADIAL = LAYERS * WIRE * math.sqrt(3) / 2  # hexagonal layers nest at sqrt(3)/2 of the wire diameter


@dataclass(frozen=True)
class Part:
    """One visual part: its mesh file stem, the body it rides on, its material."""

    name: str
    body: str  # "stator", "flexure_stage" or "head"
    material: str
    mesh: trimesh.Trimesh


def _along_x(mesh: trimesh.Trimesh, x0: float, x1: float) -> trimesh.Trimesh:
    """Turn a z-axis solid (centred on z = 0) onto the x axis spanning [x0, x1]."""
    mesh = mesh.copy()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    mesh.apply_translation([(x0 + x1) / 2, 0, 0])
    return mesh


def _tube(r_in: float, r_out: float, x0: float, x1: float) -> trimesh.Trimesh:
    return _along_x(trimesh.creation.annulus(r_in, r_out, height=x1 - x0, sections=64), x0, x1)


def _disk(r: float, x0: float, x1: float) -> trimesh.Trimesh:
    return _along_x(trimesh.creation.cylinder(radius=r, height=x1 - x0, sections=64), x0, x1)


def _arc(r_in: float, r_out: float, a0: float, a1: float, x0: float, x1: float, n: int = 16) -> trimesh.Trimesh:
    """Closed arc-segment magnet: a ring sector between angles a0 and a1 (rad) about x."""
    ang = np.linspace(a0, a1, n + 1)
    ring = [(r, x) for x in (x0, x1) for r in (r_in, r_out)]  # 4 corners of the rectangular section
    verts = np.array([[x, r * math.cos(a), r * math.sin(a)] for a in ang for r, x in ring])
    faces = []
    for i in range(n):  # side walls between consecutive sections: the section loop is 0-1-3-2
        s, t = 4 * i, 4 * (i + 1)
        for u, v in ((0, 1), (1, 3), (3, 2), (2, 0)):
            faces += [[s + u, t + u, t + v], [s + u, t + v, s + v]]
    end = 4 * n
    faces += [[0, 1, 3], [0, 3, 2], [end, end + 3, end + 1], [end, end + 2, end + 3]]
    mesh = trimesh.Trimesh(verts, np.array(faces), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _box(center: tuple[float, float, float], size: tuple[float, float, float], angle: float = 0.0) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=size)
    box.apply_translation(center)
    box.apply_transform(trimesh.transformations.rotation_matrix(angle, [1, 0, 0]))
    return box


def _flexure_unit(angle: float) -> trimesh.Trimesh:
    """One multiple compound parallelogram flexure (Fig. 1a) lying radially at ``angle`` about x.

    Six beams, h = 0.4 mm thick along x and b = 4 mm wide: five of length l = 22 mm and one of l1 = 18 mm
    (Sec. 2.1), joined by rigid blocks; the intermediate blocks are the moving secondary stage.
    """
    b, h, l, l1 = 4 * MM, 0.4 * MM, 22 * MM, 18 * MM
    r0 = 22 * MM  # assumed: beams start at the head plate's rim
    parts = []
    for i, length in enumerate((l, l, l, l, l, l1)):
        x = 1.5 * MM + i * 1.6 * MM
        parts.append(_box((x, r0 + 1 * MM + length / 2, 0), (h, length, b)))
    parts.append(_box((5.5 * MM, r0 + 0.5 * MM, 0), (9.6 * MM, 1 * MM, b)))
    parts.append(_box((5.5 * MM, r0 + l + 1.5 * MM, 0), (9.6 * MM, 1 * MM, b)))
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(angle, [1, 0, 0]))
    return mesh


def stage_parts() -> list[Part]:
    """Every visual part of the stage, in its body's frame (all bodies share the stator frame at rest)."""
    r_coil_in = COIL_MEAN_DIAMETER / 2 - COIL_RADIAL / 2
    r_coil_out = COIL_MEAN_DIAMETER / 2 + COIL_RADIAL / 2
    parts = [
        Part("back_plate", "stator", "carbon steel 1020", _disk(24 * MM, -52 * MM, -48 * MM)),
        Part("motor_case", "stator", "carbon steel 1020", _tube(21 * MM, 24 * MM, -48 * MM, -6 * MM)),
        Part("center_pole", "stator", "carbon steel 1020", _disk(13.6 * MM, -48 * MM, -4 * MM)),
        Part("encoder_reader", "stator", "aluminium 6061", _box((5 * MM, 31 * MM, 0), (16 * MM, 8 * MM, 12 * MM))),
        Part("flexure_holder", "stator", "aluminium 6061", _tube(47 * MM, 52 * MM, 0, 12 * MM)),
    ]
    for i in range(6):  # six arc magnets inside the 48 mm case (Sec. 2.2); 54 deg each, 6 deg gaps
        a0 = math.radians(60 * i + 3)
        parts.append(Part(f"magnet_{i + 1}", "stator", "NdFeB", _arc(17.2 * MM, 21 * MM, a0, a0 + math.radians(54),
                                                                    -40 * MM, -12 * MM)))
    parts += [
        Part("coil", "head", "copper coil", _tube(r_coil_in, r_coil_out, -2 * MM - COIL_LENGTH, -2 * MM)),
        Part("bobbin", "head", "aluminium 6061", _tube(r_coil_in - 0.6 * MM, r_coil_in, -46 * MM, 0.0)),
        Part("head", "head", "aluminium 2A21", _disk(22 * MM, 0.0, 5 * MM)),
        Part("encoder_ruler", "head", "steel scale", _box((5 * MM, 25 * MM, 0), (30 * MM, 1 * MM, 6 * MM))),
        Part("ruler_holder", "head", "aluminium 6061", _box((5 * MM, 22.8 * MM, 0), (24 * MM, 3.4 * MM, 8 * MM))),
    ]
    for i in range(3):  # three flexures at 120 deg (Fig. 1b); their blocks ride on the intermediate stage
        parts.append(Part(f"flexure_{i + 1}", "flexure_stage", "aluminium 2A21",
                          _flexure_unit(math.radians(90 + 120 * i))))
    return parts


def build_assets(directory: Path | None = None) -> list[Path]:
    """Write one binary STL per part (default: the packaged ``assets/meshes``); returns the paths written."""
    directory = directory if directory is not None else resources.mesh_dir()
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for part in stage_parts():
        path = directory / f"{part.name}.stl"
        tmp = path.with_suffix(".stl.tmp")
        part.mesh.export(tmp, file_type="stl")
        tmp.replace(path)
        written.append(path)
    return written


def mover_mass() -> dict[str, float]:
    """Mass (kg) of each moving part (head body) from volume x density, and the total."""
    masses = {p.name: abs(p.mesh.volume) * DENSITY[p.material] for p in stage_parts() if p.body == "head"}
    masses["total"] = sum(masses.values())
    return masses
