"""A mannequin on the SMPL template skeleton: rigid capsules and ellipsoids, one group per joint (numpy).

Every part is fixed in the frame of one joint: a point x in the joint's canonical (Y-up) rest
frame is drawn at P_j + G_j @ x, with (P, G) from tram_engine.skeleton.forward_kinematics, so the
rendered body moves exactly with the ground-truth joints. Proportions are for the 1.70 m template
and scale with the person's stature. The head carries hair, eyes, nose, mouth and ears, and the
skin shows at the face, neck, forearms and hands, so that face-based person detectors fire.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..skeleton import LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS
from .motion import TEMPLATE_HEIGHT

MATERIALS = ("skin", "hair", "shirt", "trousers", "shoes", "eyes", "lips", "print", "trim")
CONTACT_HEIGHT_M = 0.05
CONTACT_SPEED_MS = 0.4

# sRGB colours the appearance is drawn from.
SKIN = ((0.96, 0.80, 0.69), (0.91, 0.71, 0.58), (0.80, 0.58, 0.45), (0.63, 0.44, 0.32), (0.44, 0.30, 0.21))
HAIR = ((0.07, 0.05, 0.04), (0.28, 0.17, 0.09), (0.60, 0.46, 0.28), (0.50, 0.50, 0.50))
SHIRT = ((0.80, 0.14, 0.14), (0.14, 0.33, 0.75), (0.18, 0.58, 0.30), (0.95, 0.74, 0.14),
         (0.92, 0.92, 0.94), (0.52, 0.20, 0.60), (0.95, 0.45, 0.10), (0.10, 0.55, 0.60))
TROUSERS = ((0.12, 0.18, 0.36), (0.09, 0.09, 0.10), (0.56, 0.48, 0.34), (0.34, 0.35, 0.38), (0.25, 0.30, 0.20))
SHOES = ((0.93, 0.93, 0.93), (0.07, 0.07, 0.07), (0.36, 0.22, 0.12), (0.70, 0.10, 0.10))
EYES = (0.04, 0.03, 0.03)
LIPS = (0.66, 0.32, 0.32)
PRINTS = ((0.96, 0.96, 0.94), (0.06, 0.06, 0.07), (0.95, 0.80, 0.20), (0.75, 0.10, 0.15), (0.15, 0.25, 0.65))
MIN_PRINT_CONTRAST = 0.25     # in luma: SIFT sees grey levels, not hue
# Print dots per part at template scale: (joint, child or None, dots, radius range in m). Torso
# ellipsoids and the upper limbs carry the print; forearms, hands and the head stay plain.
PRINT_LAYOUT = ((3, None, 10, (0.016, 0.028)), (6, None, 10, (0.016, 0.028)), (9, None, 14, (0.016, 0.028)),
                (16, 18, 5, (0.012, 0.02)), (17, 19, 5, (0.012, 0.02)),
                (0, None, 8, (0.016, 0.026)), (1, 4, 7, (0.016, 0.026)), (2, 5, 7, (0.016, 0.026)),
                (4, 7, 4, (0.014, 0.022)), (5, 8, 4, (0.014, 0.022)))
DOT_RAISE = 0.4               # a dot's centre sits this far (in its radius) outside the cloth


@dataclass(frozen=True)
class Part:
    """A capsule from p0 to p1 (radii r0, r1) or an ellipsoid at p0 with semi-axes `radii`."""

    joint: int
    material: str
    kind: str                    # "capsule" or "ellipsoid"
    p0: tuple
    p1: tuple = (0.0, 0.0, 0.0)
    r0: float = 0.0
    r1: float = 0.0
    radii: tuple = (0.0, 0.0, 0.0)


def _ell(joint, material, centre, radii):
    return Part(joint, material, "ellipsoid", tuple(centre), radii=tuple(radii))


def _cap(joint, material, rest, child, r0, r1):
    return Part(joint, material, "capsule", (0.0, 0.0, 0.0), tuple(rest[child] - rest[joint]), r0, r1)


def body_parts(rest_joints: np.ndarray, height: float, rng: np.random.Generator | None = None) -> list[Part]:
    """The mannequin for rest joints (24,3) of a person `height` metres tall; with `rng`, its clothes
    carry a print laid out by rng."""
    J = np.asarray(rest_joints, dtype=np.float64)
    k = height / TEMPLATE_HEIGHT
    parts = [
        _ell(0, "trousers", (0, -0.03, -0.005), (0.165, 0.115, 0.11)),
        _ell(3, "shirt", (0, 0.07, 0.0), (0.145, 0.11, 0.095)),
        _ell(6, "shirt", (0, 0.06, 0.005), (0.15, 0.10, 0.10)),
        _ell(9, "shirt", (0, 0.09, -0.005), (0.17, 0.13, 0.105)),
        _ell(15, "skin", (0, 0.035, 0.01), (0.077, 0.11, 0.095)),
        _ell(15, "hair", (0, 0.065, -0.018), (0.083, 0.095, 0.092)),
        _ell(15, "eyes", (0.032, 0.045, 0.092), (0.012, 0.010, 0.008)),
        _ell(15, "eyes", (-0.032, 0.045, 0.092), (0.012, 0.010, 0.008)),
        _ell(15, "skin", (0, 0.018, 0.104), (0.013, 0.022, 0.016)),
        _ell(15, "lips", (0, -0.028, 0.094), (0.024, 0.007, 0.010)),
        _ell(15, "skin", (0.077, 0.03, 0.0), (0.012, 0.026, 0.018)),
        _ell(15, "skin", (-0.077, 0.03, 0.0), (0.012, 0.026, 0.018)),
        _ell(7, "shoes", (0, -0.05, 0.04), (0.048, 0.04, 0.125)),
        _ell(8, "shoes", (0, -0.05, 0.04), (0.048, 0.04, 0.125)),
        _ell(10, "shoes", (0, -0.01, 0.02), (0.045, 0.03, 0.045)),
        _ell(11, "shoes", (0, -0.01, 0.02), (0.045, 0.03, 0.045)),
        _ell(20, "skin", (0.075, -0.005, 0.0), (0.08, 0.022, 0.045)),
        _ell(21, "skin", (-0.075, -0.005, 0.0), (0.08, 0.022, 0.045)),
    ]
    scaled = [Part(p.joint, p.material, p.kind, tuple(np.multiply(p.p0, k)), radii=tuple(np.multiply(p.radii, k)))
              for p in parts]
    limbs = [  # (joint, child, r_joint, r_child, material) at template scale
        (12, 15, 0.048, 0.045, "skin"),
        (13, 16, 0.055, 0.055, "shirt"), (14, 17, 0.055, 0.055, "shirt"),
        (16, 18, 0.052, 0.042, "shirt"), (17, 19, 0.052, 0.042, "shirt"),
        (18, 20, 0.040, 0.031, "skin"), (19, 21, 0.040, 0.031, "skin"),
        (1, 4, 0.080, 0.058, "trousers"), (2, 5, 0.080, 0.058, "trousers"),
        (4, 7, 0.056, 0.042, "trousers"), (5, 8, 0.056, 0.042, "trousers"),
    ]
    scaled += [_cap(j, mat, J, c, r0 * k, r1 * k) for j, c, r0, r1, mat in limbs]
    if rng is not None:
        scaled += _print_dots(scaled, rng, k)
    return scaled


def _print_dots(parts: list[Part], rng: np.random.Generator, k: float) -> list[Part]:
    """Small spheres half out of the cloth of the parts named in PRINT_LAYOUT (shirt or trousers)."""
    dots = []
    for joint, child, count, (r_lo, r_hi) in PRINT_LAYOUT:
        cloth = next(p for p in parts if p.joint == joint and p.material in ("shirt", "trousers")
                     and (p.kind == "ellipsoid") == (child is None))
        material = "print" if cloth.material == "shirt" else "trim"
        for _ in range(count):
            rho = k * rng.uniform(r_lo, r_hi)
            if cloth.kind == "ellipsoid":
                u = rng.normal(size=3)
                u /= np.linalg.norm(u)
                radii = np.asarray(cloth.radii)
                point = np.asarray(cloth.p0) + radii * u
                normal = u / radii
            else:
                p0, p1 = np.asarray(cloth.p0), np.asarray(cloth.p1)
                axis = (p1 - p0) / np.linalg.norm(p1 - p0)
                e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
                e1 /= np.linalg.norm(e1)
                t, phi = rng.uniform(0.15, 0.8), rng.uniform(0, 2 * np.pi)
                normal = np.cos(phi) * e1 + np.sin(phi) * np.cross(axis, e1)
                point = p0 + t * (p1 - p0) + (cloth.r0 + t * (cloth.r1 - cloth.r0)) * normal
            centre = point + DOT_RAISE * rho * normal / np.linalg.norm(normal)
            dots.append(_ell(joint, material, centre, (rho, rho, rho)))
    return dots


def appearance(rng: np.random.Generator, print_rng: np.random.Generator | None = None) -> dict:
    """sRGB colour per material for one person; the print colours come from print_rng (default rng)."""
    pick = lambda palette: tuple(float(v) for v in palette[int(rng.integers(len(palette)))])
    colours = {"skin": pick(SKIN), "hair": pick(HAIR), "shirt": pick(SHIRT), "trousers": pick(TROUSERS),
               "shoes": pick(SHOES), "eyes": EYES, "lips": LIPS}
    print_rng = print_rng or rng
    for material, cloth in (("print", "shirt"), ("trim", "trousers")):
        options = [c for c in PRINTS if abs(_luma(c) - _luma(colours[cloth])) >= MIN_PRINT_CONTRAST]
        colours[material] = tuple(float(v) for v in options[int(print_rng.integers(len(options)))])
    return colours


def _luma(srgb) -> float:
    return float(np.dot([0.299, 0.587, 0.114], srgb))


def _lowest(part: Part, P: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Lowest world z of one part over frames; P (F,24,3), G (F,24,3,3)."""
    Pj, Gj = P[:, part.joint], G[:, part.joint]
    if part.kind == "ellipsoid":
        centre_z = Pj[:, 2] + Gj[:, 2] @ np.asarray(part.p0)
        return centre_z - np.linalg.norm(Gj[:, 2] * np.asarray(part.radii), axis=-1)
    a = Pj[:, 2] + Gj[:, 2] @ np.asarray(part.p0) - part.r0
    b = Pj[:, 2] + Gj[:, 2] @ np.asarray(part.p1) - part.r1
    return np.minimum(a, b)


def lowest_point(parts: list[Part], P: np.ndarray, G: np.ndarray, joints=None) -> np.ndarray:
    """(F,) lowest surface z of the parts (optionally only those on `joints`)."""
    chosen = [p for p in parts if joints is None or p.joint in joints]
    return np.min([_lowest(p, P, G) for p in chosen], axis=0)


def foot_contacts(parts: list[Part], P: np.ndarray, G: np.ndarray, fps: float) -> np.ndarray:
    """(F,2) bool, left / right: the shoe within 5 cm of the floor (z = 0) and its ankle or toe
    joint slower than 0.4 m/s."""
    out = []
    for foot in (LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS):
        low = lowest_point(parts, P, G, foot) < CONTACT_HEIGHT_M
        speed = np.linalg.norm(np.gradient(P[:, list(foot)], axis=0), axis=-1).min(-1) * fps
        out.append(low & (speed < CONTACT_SPEED_MS))
    return np.stack(out, axis=-1)


def _revolve(offsets: np.ndarray, radii: np.ndarray, segments: int):
    """Surface of revolution about +Z; the first and last profile points are poles (radius 0).
    Returns vertices (N,3) and faces (list of index tuples, counter-clockwise seen from outside)."""
    phi = np.arange(segments) * (2 * np.pi / segments)
    rings = [np.stack([r * np.cos(phi), r * np.sin(phi), np.full(segments, z)], axis=1)
             for z, r in zip(offsets[1:-1], radii[1:-1])]
    verts = np.concatenate([[[0.0, 0.0, offsets[0]]], *rings, [[0.0, 0.0, offsets[-1]]]])
    n_rings = len(rings)
    ring = lambda i, s: 1 + i * segments + s % segments
    top = len(verts) - 1
    faces = [(0, ring(0, s + 1), ring(0, s)) for s in range(segments)]
    for i in range(n_rings - 1):
        faces += [(ring(i, s), ring(i, s + 1), ring(i + 1, s + 1), ring(i + 1, s)) for s in range(segments)]
    faces += [(ring(n_rings - 1, s), ring(n_rings - 1, s + 1), top) for s in range(segments)]
    return verts, faces


def part_mesh(part: Part, segments: int = 18, cap_steps: int = 5):
    """(vertices (N,3) in the joint's canonical frame, faces) of one part."""
    if part.kind == "ellipsoid":
        theta = np.linspace(-np.pi / 2, np.pi / 2, 2 * cap_steps + 1)
        verts, faces = _revolve(np.sin(theta), np.cos(theta), segments)
        return verts * np.asarray(part.radii) + np.asarray(part.p0), faces
    p0, p1 = np.asarray(part.p0, dtype=np.float64), np.asarray(part.p1, dtype=np.float64)
    length = float(np.linalg.norm(p1 - p0))
    theta = np.linspace(-np.pi / 2, 0.0, cap_steps + 1)
    offsets = np.concatenate([part.r0 * np.sin(theta), length + part.r1 * np.sin(-theta[::-1])])
    radii = np.concatenate([part.r0 * np.cos(theta), part.r1 * np.cos(theta[::-1])])
    verts, faces = _revolve(offsets, radii, segments)
    axis = (p1 - p0) / max(length, 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    return p0 + verts @ np.stack([e1, e2, axis]), faces
