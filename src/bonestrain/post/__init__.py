"""Post-processing: strain sites, sections, signals."""
