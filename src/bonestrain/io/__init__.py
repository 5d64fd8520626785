"""File formats at the edges: VTU meshes, polydata, result tables."""
