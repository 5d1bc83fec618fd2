"""The one exception of the Blender-side modules; runs inside the Blender environment."""


class ExtractError(Exception):
    """A failure with a reason code the main process turns into an IngestError."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
        self.message = message
