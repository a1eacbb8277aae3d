"""World stage: human in world = camera-to-world composed with human-in-camera; floor alignment."""

from .compose import compose_person, floor_height_from_feet, shift_result_vertically

__all__ = ["compose_person", "floor_height_from_feet", "shift_result_vertically"]
