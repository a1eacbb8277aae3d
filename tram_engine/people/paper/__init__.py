"""Paper people backend: TRAM's own detector (ViTDet), segmenter (SAM) and tracker (DEVA)."""
