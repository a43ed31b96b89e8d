"""spray-stack: robotic spray painting of complex curved surfaces."""
