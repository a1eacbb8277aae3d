"""Motion clean-up: jitter filters (filters), foot locking and floor snap (feet), all plain numpy;
bake applies them to an armature as a new action."""
