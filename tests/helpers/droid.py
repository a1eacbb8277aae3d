"""A DROID network whose update operator predicts the same flow everywhere, for SLAM tests."""

import torch

from tram_engine.camera.droid.net import DroidNet


def constant_flow_net(flow_px: float) -> DroidNet:
    torch.manual_seed(0)
    net = DroidNet().eval()
    with torch.no_grad():
        net.update.delta[2].weight.zero_()
        net.update.delta[2].bias.fill_(flow_px)
    return net
