"""System identification of the monitored loops (`idtool identify`)."""
