"""Musculoskeletal stage: OpenSim runs, OpenSim file formats, load histories."""
