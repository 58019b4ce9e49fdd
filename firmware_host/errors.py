"""The firmware_host package's exceptions."""


class UserError(Exception):
    """A problem with what the user asked for; `wirearm` prints it as one line, exit status 2.

    Lives in its own module (not in `cli`) so that `python -m firmware_host.cli`, which loads
    `cli` a second time as `__main__`, still catches the one class every command raises.
    """
