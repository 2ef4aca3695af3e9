"""Kinematic COM constraints at run time (paper section 4.2, equations (3) and (4)).

`twister build-constraints NAME` (planner/centroidal/build_constraints.py) stores, for every effector,
a polytope K_i of the COM positions the character can reach, expressed in a contact frame:

- surface effector (a sole, a palm): the effector's contact frame itself, z = contact normal.
  The COM in that frame is the COM with the effector flat on the mat ("snap the contact frame
  flat"), whatever the base does.
- point effector (a quadruped foot): origin at the foot's contact point (a foot sphere's
  lowest point: its centre minus r along the base's z axis, the mat normal at run time),
  axes of the character's base. A point contact does not fix the foot's orientation (a
  sphere rolls), so the frame follows the body instead. At run
  time the rotation of a point contact is the heading frame `heading_rotation(yaw)` (z = the
  mat's normal, x = the direction the base faces), so `Contact.rotation` of a point foot must
  be Rz(heading) for these polytopes to mean anything; `effector_contact` builds it that way.

A contact at (R, p) moves K_i to the world: c in K_i  <=>  K_i R^T (c - p) <= k_i. A phase's
kinematic polytope is the intersection of its contacts' polytopes (equation (4)), assuming the
limbs independent as the paper does.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.centroidal.contacts import Contact, Phase, point_contact, surface_contact
from planner.centroidal.polytopes import Polytope, intersection
from planner.characters import CHARACTERS_DIR, Character, load_character


class MissingConstraintsError(FileNotFoundError):
    """The character's kinematic data file has not been built."""


def heading_rotation(yaw: float) -> np.ndarray:
    """Rotation about the world z axis by `yaw` (rad): the frame of a point contact."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading_of(rotation: np.ndarray) -> float:
    """Yaw of a rotation matrix: the angle of its x axis projected on the ground."""
    R = np.asarray(rotation, float)
    return math.atan2(R[1, 0], R[0, 0])


def constraints_file(character_name: str) -> Path:
    character = load_character(character_name)
    try:
        fname = character.config["kinematics"]["file"]
    except KeyError:
        raise ValueError(f"{character.source}: [kinematics] file is missing") from None
    return CHARACTERS_DIR / fname


@functools.cache
def _load(character_name: str) -> dict:
    path = constraints_file(character_name)
    if not path.is_file():
        raise MissingConstraintsError(
            f"no kinematic constraints for {character_name!r} at {path}: "
            f"run `twister build-constraints {character_name}`"
        )
    with np.load(path, allow_pickle=False) as z:
        raw = {k: z[k] for k in z.files}
    settings = json.loads(str(raw["settings"]))
    character = load_character(character_name)
    stored = settings.get("effectors", {})
    # the polytopes are relative to the contact point: a foot sphere added, resized or
    # removed in the TOML moves it as surely as another frame does
    stale = [
        n
        for n, spec in character.effectors.items()
        if n in stored
        and (stored[n]["frame"], stored[n]["kind"], stored[n].get("sphere_radius"))
        != (spec.frame, spec.kind, spec.sphere_radius)
    ]
    if stale:
        warnings.warn(
            f"{path.name} was built for other effector frames ({', '.join(stale)}): "
            f"run `twister build-constraints {character_name}`",
            stacklevel=3,
        )
    polytopes = {}
    for name in (str(e) for e in raw["effectors"]):
        polytopes[name] = Polytope(raw[f"{name}.A"], raw[f"{name}.b"], raw[f"{name}.vertices"])
    return {
        "path": path,
        "polytopes": polytopes,
        "settings": settings,
        "samples": int(raw["samples"]),
        "kept": int(raw["kept"]),
        "seed": int(raw["seed"]),
        "date": str(raw["date"]),
    }


def constraints_info(character_name: str) -> dict:
    """Provenance of the loaded data file: path, samples, kept, seed, date, settings."""
    d = _load(character_name)
    return {k: v for k, v in d.items() if k != "polytopes"}


def effector_polytope(character_name: str, effector: str) -> Polytope:
    """K_i in the effector's contact frame (see the module docstring for the frame)."""
    polytopes = _load(character_name)["polytopes"]
    try:
        return polytopes[effector]
    except KeyError:
        load_character(character_name).effector(effector)  # unknown effector: names the choices
        raise KeyError(
            f"{_load(character_name)['path'].name} has no polytope for {effector!r}: "
            f"run `twister build-constraints {character_name}`"
        ) from None


def contact_polytope(character_name: str, contact: Contact) -> Polytope:
    """K_i moved to the contact placement: c in it iff K_i R^T (c - p) <= k_i."""
    return effector_polytope(character_name, contact.effector).transformed(
        contact.rotation, contact.translation
    )


def phase_polytope(character_name: str, phase: Phase) -> Polytope:
    """Equation (4): the stacked constraints of every active contact, world coordinates."""
    return intersection(contact_polytope(character_name, c) for c in phase.contacts)


def effector_contact(character: Character, effector: str, data: pin.Data) -> Contact:
    """The contact an effector makes at the configuration whose kinematics `data` holds.

    `data` needs frame placements (pin.framesForwardKinematics). Surface effectors take the
    contact frame's placement; point effectors their contact point (a foot sphere's lowest
    point, r below its centre along the mat normal, world z) and the heading of the base,
    following the convention of the polytopes.
    """
    spec = character.effector(effector)
    M = data.oMf[spec.frame_id]
    if spec.is_surface:
        return surface_contact(
            spec.name,
            M.rotation.copy(),
            M.translation.copy(),
            # a surface effector has a half size
            spec.half_size[0],  # type: ignore[index]
            spec.half_size[1],  # type: ignore[index]
            spec.friction,
        )
    R = heading_rotation(heading_of(data.oMi[1].rotation))
    return point_contact(spec.name, R, spec.contact_points(M, R[:, 2])[0], spec.friction)


def reference_phase(character_name: str) -> Phase:
    """The reference posture's contacts (character.q_ref, reference_contacts)."""
    character = load_character(character_name)
    data = character.model.createData()
    pin.framesForwardKinematics(character.model, data, character.q_ref)
    return Phase(tuple(effector_contact(character, n, data) for n in character.reference_contacts))
