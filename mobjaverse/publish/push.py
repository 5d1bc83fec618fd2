"""Upload a published folder to a dataset repository on the Hugging Face Hub (``huggingface_hub``)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from mobjaverse_schemas import layout

log = logging.getLogger(__name__)


def push(
    folder: str | os.PathLike,
    repo: str,
    *,
    token: str | None = None,
    endpoint: str | None = None,
    private: bool = False,
    message: str = "Upload dataset with mobjaverse publish",
) -> str:
    """Create the dataset repository ``repo`` when missing and upload ``folder`` as one commit.

    ``endpoint`` (or ``HF_ENDPOINT``) points at another Hub; ``token`` defaults to the logged-in one
    (``HF_TOKEN``). Returns the commit URL.
    """
    try:
        from huggingface_hub import HfApi
    except ImportError as e:
        raise ImportError("--push needs huggingface_hub: pip install 'mobjaverse[publish]'") from e
    folder = Path(folder)
    if not layout.card_file(folder).is_file():
        raise FileNotFoundError(f"{folder} is not a published dataset folder (no README.md)")
    api = HfApi(endpoint=endpoint, token=token)
    api.create_repo(repo, repo_type="dataset", private=private, exist_ok=True)
    info = api.upload_folder(folder_path=str(folder), repo_id=repo, repo_type="dataset", commit_message=message)
    url = getattr(info, "commit_url", None) or str(info)
    log.info("pushed %s to %s: %s", folder, repo, url)
    return url
