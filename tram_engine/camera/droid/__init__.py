"""The paper's camera backend: masked DROID-SLAM in plain PyTorch (CPU, CUDA, MPS)."""
