"""Body stage: SMPL parameters in the camera frame. Backends land here (lite landmark fit, paper VIMO)."""
