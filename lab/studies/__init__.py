"""Studies over many robots: which of the papers' findings hold for every plausible robot of the build."""
