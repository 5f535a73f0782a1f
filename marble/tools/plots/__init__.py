"""``marble figure fig3|fig5``: the paper's figures as PNG files (``paper`` draws them, ``command`` is the CLI)."""
