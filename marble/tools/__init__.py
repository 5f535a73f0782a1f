"""The tools floor: the ``marble`` command (``cli``) and its subcommands, one module or package per feature
(``up``, ``status``, ``impedance``, ``schemas``, ``wire``, ``soak``, ``experiment``, ``plots``). Tools import the
library and start services as processes; nothing below imports a tool."""
