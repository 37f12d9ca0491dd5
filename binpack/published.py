"""Published figures the project is measured against (Han et al. Table III; Zhao et al. 2021 Table 3).

``TABLE_III``: the paper's Table III (RS, CUT-1, CUT-2; mean #items, utilisation %), in
its setting. ``ZHAO_2021``: Zhao et al. (AAAI 2021) Table 3, utilisation % of their DRL
agent with 1 orientation and with the l/w swap (2 orientations).

Example:
    >>> TABLE_III["diffusion RL (the paper)"]["rs"]
    (13.9, 57.9)
"""

DATASETS = ("rs", "cut1", "cut2")

TABLE_III = {
    "Boundary rule (online)": {"rs": (8.7, 34.9), "cut1": (10.8, 41.2), "cut2": (11.1, 40.8)},
    "BPH (online)": {"rs": (8.7, 35.4), "cut1": (13.5, 51.9), "cut2": (13.1, 49.2)},
    "LBP (offline)": {"rs": (12.9, 54.7), "cut1": (14.9, 59.1), "cut2": (15.2, 59.5)},
    "BPP (online, Zhao 2021)": {"rs": (11.9, 49.7), "cut1": (15.1, 60.1), "cut2": (17.6, 69.6)},
    "diffusion RL (the paper)": {"rs": (13.9, 57.9), "cut1": (16.7, 64.1), "cut2": (16.5, 63.2)},
}

ZHAO_2021 = {
    1: {"rs": (12.2, 50.5), "cut1": (19.1, 73.4), "cut2": (17.5, 66.9)},
    2: {"rs": (None, 62.1), "cut1": (None, 76.2), "cut2": (None, 70.2)},
}
