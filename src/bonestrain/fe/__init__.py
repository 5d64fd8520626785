"""Finite element engine: element kernels, assembly, solvers, multi-case statics,
couplings and strain/stress recovery. Linear elasticity, small strain, SI units."""
