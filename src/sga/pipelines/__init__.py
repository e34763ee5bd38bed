"""Workflows as library functions (no argparse): the commands are thin wrappers."""
