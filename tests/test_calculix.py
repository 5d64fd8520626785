"""Cross-check against an independent solver: the same tibia mesh and loads in
CalculiX (ccx) give the same displacements and principal strains."""
import shutil

import numpy as np
import pytest

from bonestrain.fe.assembly import element_strains, stiffness_matrix
from bonestrain.fe.couplings import rbe3_load_matrix
from bonestrain.fe.materials import isotropic_D
from bonestrain.fe.recovery import principal
from bonestrain.fe.static import StaticModel
from bonestrain.io.calculix import read_dat, run_ccx, write_inp
from bonestrain.mesh.surface import read_matlab_triangulation
from bonestrain.mesh.tetra import mesh_surface


def test_deck_round_trip_counts(tmp_path):
    from bonestrain.mesh.primitives import box_mesh
    m = box_mesh(1, 1, 1, 0.5)
    p = write_inp(tmp_path / "b.inp", m.points, m.cells, np.where(np.arange(len(m.cells)) % 2, 1e9, 2e9), 0.3,
                  fixed_dofs=[0, 1, 2], loads=np.ones(3 * len(m.points)))
    text = p.read_text()
    assert text.count("*MATERIAL") == 2 and text.count("TYPE=C3D4") == 2
    assert text.count("\n1, 1, 1, 0.0") == 1


@pytest.mark.skipif(shutil.which("ccx") is None, reason="CalculiX (ccx) not installed")
@pytest.mark.parametrize("order", [1, 2])
def test_tibia_matches_calculix(data_root, tmp_path, order):
    s = read_matlab_triangulation(data_root / "bones-lhdl-ct/tibia_no_fib_r.mat")
    m = mesh_surface(s, size=7e-3, order=order)
    E = np.full(len(m.cells), 17e9)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(E, 0.3))
    # long axis: the CT z axis; distal 15 mm fixed, a knee-like wrench on the top 10 mm
    z = m.points[:, 2]
    sn = m.surface_nodes
    distal = sn[z[sn] < z.min() + 0.015]
    top = sn[z[sn] > z.max() - 0.010]
    fixed = (3 * distal[:, None] + np.arange(3)).ravel()
    f = rbe3_load_matrix(m.points, top, m.points[top].mean(axis=0)) @ np.array([150., -90, -2500, 20, 35, 4])
    ours = StaticModel.build(K, m.points, fixed).solve(f)
    inp = write_inp(tmp_path / "tibia.inp", m.points, m.cells, E, 0.3, fixed_dofs=fixed, loads=f)
    U, eps_ip = read_dat(run_ccx(inp), len(m.points), len(m.cells))
    u = ours.U.reshape(-1, 3)
    assert np.linalg.norm(U - u) / np.linalg.norm(u) < 0.005
    assert np.abs(U - u).max() < 0.005 * np.abs(u).max()
    # principal strains: ours at the element centroid vs the mean of ccx's
    # integration points (exact for tet4; for tet10 both are the element mean
    # of a linear strain field only approximately, so compare ccx's integration
    # points with ours at the same points)
    if order == 1:
        ours_e = element_strains(m.points, m.cells, ours.U)
        ccx_e = eps_ip[:, 0]
    else:
        from bonestrain.fe.assembly import shape_gradients, strain_displacement, element_dofs
        from bonestrain.fe.elements import TET10
        dNdx, _ = shape_gradients(m.points, m.cells, TET10, TET10.quad_points)
        B = strain_displacement(dNdx)
        ours_e = np.einsum("eqij,ej->eqi", B, ours.U[element_dofs(m.cells)]).reshape(-1, 6)
        # ccx's C3D10 uses the same 4-point rule; match the points by sorting
        # within each element on the strain values is unsafe, so compare the
        # per-element mean, which is rule-independent for matching point sets
        ours_e = ours_e.reshape(len(m.cells), -1, 6).mean(axis=1)
        ccx_e = eps_ip.mean(axis=1)
    p_ours, p_ccx = principal(ours_e), principal(ccx_e)
    scale = np.abs(p_ours).max()
    assert np.abs(p_ours - p_ccx).max() < 0.005 * scale
    big = np.abs(p_ours[:, 0]) > 0.1 * scale
    assert np.median(np.abs(p_ours[big, 0] / p_ccx[big, 0] - 1)) < 0.005
