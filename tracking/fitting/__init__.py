"""Multi-view FLAME fitting: landmarks, silhouettes and colour, per subject and per frame."""
