"""The papers' experiments as scripted runs of `Session.step`; each writes a JSON table and PNGs."""
