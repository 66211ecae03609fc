"""The ``dpdp`` subcommands: each module holds only its flags (``add_arguments``) and one
call (``run(args) -> int``) into the library modules of ``experiments``."""
