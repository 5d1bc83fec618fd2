"""The closed vocabularies of the clip table's string columns: categories and split names.

Every module that writes or reads these values imports them from here (the curation stages, the
report, the generator of synthetic data, the Mobjaverse release reader), so a name is spelled once.
"""

from __future__ import annotations

#: the eight categories of the Mobjaverse release (``category`` column)
CATEGORIES = ("aquatic", "avian", "biped", "hexapod", "octopod", "others", "quadruped", "serpentine")

#: split names (``split`` column): training clips, held-out clips of topologies seen in training, and clips
#: of topologies never seen in training
TRAIN = "train"
VAL_SEEN = "val_seen"
VAL_UNSEEN = "val_unseen"
SPLITS = (TRAIN, VAL_SEEN, VAL_UNSEEN)
#: the validation splits, in report order
VALIDATION_SPLITS = (VAL_SEEN, VAL_UNSEEN)
