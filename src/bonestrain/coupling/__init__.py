"""Registration of the FE bone to the musculoskeletal body, and the load model:
joint couplings, muscle attachment patches, boundary conditions, unit load cases."""
