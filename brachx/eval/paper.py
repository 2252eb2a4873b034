"""The paper's published numbers, printed beside ours: Table 1 of *Imitation Learning-based
Control of Brachiation Motion with Anthropomorphic Hands* (per swing)."""

PAPER_TABLE1 = {
    "pd": {
        "control_mode": "offline",
        "recovery": "poor",
        "compute_s": 30.0,
        "success": 1.00,
        "energy_J": 19.5,
        "cycle_s": 1.286,
    },
    "gail": {
        "control_mode": "online",
        "recovery": "better",
        "compute_s": 0.00008,
        "success": 0.58,
        "energy_J": 100.0,
        "cycle_s": 2.0,
    },
}
