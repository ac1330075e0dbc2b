"""``python -m fleetbid.cli``: the ``fleetbid`` command."""

from fleetbid.cli import entry

if __name__ == "__main__":
    entry()
