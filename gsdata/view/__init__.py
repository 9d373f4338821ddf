"""`gsdata view ROOT`: a local web 3D viewer (viser) of one sequence: calibrated cameras as frustums
showing their frames, the 3D landmarks, the tracked mesh over time and a trained avatar's Gaussians."""
