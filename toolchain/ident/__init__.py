"""System identification of the monitored loops (`idtool identify`)."""

__all__: list[str] = []
