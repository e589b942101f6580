"""Names shared by every stage, with no Storm import, so the command line and the simulator can
use them cheaply."""

MASK_MODES = ("support", "partition", "certified")
"""How a mask may be grown: the policy's support, the paper's partition, or anything certified."""

DEFAULT_MASK_MODE = "certified"
"""The default: it leaves each robot a real choice at about half of its decisions (README)."""
