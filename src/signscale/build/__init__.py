"""The bulk build: one image end to end (:mod:`.pipeline`) and the batch logic (:mod:`.run`)."""
