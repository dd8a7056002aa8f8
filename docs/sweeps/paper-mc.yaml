# Eight vehicles drawn around the paper's with companion tune's Monte-Carlo spread (mass x0.8-1.2,
# drag x0.5-2, inertia x0.8-1.25, motor lag + 0-30 ms; companion/montecarlo.py), seed 0.
notes: "8 vehicles drawn around paper.yaml, seed 0"
distribution: {base: paper, n: 8, seed: 0}
