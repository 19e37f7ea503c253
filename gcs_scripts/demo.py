"""`make demo`: for now the offline reproduction of the paper's case studies (the SIL flight replaces it)."""

from gcs_scripts import paper


def main(argv: list[str] | None = None) -> int:
    return paper.main(argv or [])
