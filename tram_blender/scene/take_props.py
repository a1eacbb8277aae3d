"""What a take stores on its Blender data: the take name and an armature's foot contact flags.

Scene building writes them and the motion tools (retarget, clean-up, export) read them, so they
live here, below both.
"""

from __future__ import annotations

import numpy as np

TAKE_PROP = "tram_take"
CONTACTS_PROP = "tram_contacts"            # flat [left, right] per frame, 0/1
CONTACT_FRAMES_PROP = "tram_contact_frames"


def store_contacts(obj, frames, contacts) -> None:
    """Keep a take's contact flags on its armature (scene frames), for foot locking later."""
    obj[CONTACT_FRAMES_PROP] = [int(f) for f in frames]
    obj[CONTACTS_PROP] = [int(v) for v in np.asarray(contacts, dtype=bool).reshape(-1)]


def stored_contacts(obj, frames) -> np.ndarray | None:
    """(F,2) contacts at these scene frames (False where the take had no estimate), or None."""
    if CONTACTS_PROP not in obj or CONTACT_FRAMES_PROP not in obj:
        return None
    keyed = np.asarray(list(obj[CONTACT_FRAMES_PROP]), dtype=np.int64)
    flags = np.asarray(list(obj[CONTACTS_PROP]), dtype=bool).reshape(-1, 2)
    out = np.zeros((len(frames), 2), dtype=bool)
    lookup = {int(f): i for i, f in enumerate(keyed)}
    for i, f in enumerate(frames):
        if int(f) in lookup:
            out[i] = flags[lookup[int(f)]]
    return out
