"""The command line and the scripted reports."""
