"""DEVA's tracker made small for tests, and a stand-in for its vote's projection."""

import torch


def tiny_tracker(net, **overrides):
    """DEVA at 48 px (shorter side) with memory sized for it: 3x5 tokens a frame."""
    from tram_engine.people.paper.deva_memory import MemorySettings
    from tram_engine.people.paper.deva_track import DevaSettings, DevaTracker

    memory = MemorySettings(top_k=5, min_mid_term_frames=2, max_mid_term_frames=3, num_prototypes=8)
    return DevaTracker(net, settings=DevaSettings(**{"size": 48, "memory": memory, **overrides}))


def identity_alignment(tracker):
    """Stand-in for the network's projection inside the vote: each detection lands where it was, so
    the consensus can be worked out by hand."""
    def align(source, target):
        masks = torch.stack([tracker._pad(source.mask) == k + 1 for k in range(source.segments)]).float()
        return torch.cat([1 - masks.amax(0, keepdim=True), masks])
    tracker._align = align
