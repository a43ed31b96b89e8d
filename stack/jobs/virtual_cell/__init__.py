"""The virtual cell (``spraystack virtual-cell``): the cell's simulated devices, found
through the simulated-device registry for each device the cell reaches over a transport, and
the Drake-simulated arm they move, in a process of their own, reached only over the
transports ``virtual_cell.replaces`` names (docs/deploy.md). It plans the part (the film
points) and hosts devices: a job, so ``drivers/`` never imports it."""
