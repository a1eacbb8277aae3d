"""Retargeting a take's motion onto other rigs: bone maps (maps), the math (solve, no bpy) and
baking into actions (bake, bpy)."""
