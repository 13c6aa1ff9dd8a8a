"""The names a command line chooses from that belong to heavy modules, in one that imports neither torch nor
pybullet: the CLI builds its choices from these at start-up, and the modules that own the names read them
from here (``models.registry`` asserts its entries are exactly ``POLICIES``).
"""

# Policies of models.registry: TransDex, its ablations, the baselines, and the diagnostic privileged-state policy.
POLICIES = (
    "transdex",
    "transdex_no_pretrain",
    "transdex_no_tactile",
    "transdex_no_diff_pred",
    "dp3",
    "vitac3d",
    "tacdex3d_p",
    "privileged",
)

# Settings of the closed-loop evaluation (evaluation.closed_loop): the paper's Tables 1 and 3.
CLOSED_LOOP_SETTINGS = ("seen", "unseen_objects", "strong_depth")

# Weight precisions a trained policy runs inference in (models.quantize): fp32 as trained, int8 on the CPU.
PRECISIONS = ("fp32", "int8")
