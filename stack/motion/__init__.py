"""Motion stages: robot model → Drake IK → TOPP-RA timing → trajectory artefact."""
