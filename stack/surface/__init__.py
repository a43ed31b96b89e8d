"""Surface stages: workpiece mesh → patches → raster strokes and gun poses → coating prediction."""
