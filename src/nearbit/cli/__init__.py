"""The command line: ``nearbit simulate | process | evaluate | demo | ...``."""
