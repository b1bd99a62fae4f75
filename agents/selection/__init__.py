"""Choosing what ships: recipes over seeds (``seeds``, ``search``), the held-out bicycles
(``heldout``), the best late checkpoint (``checkpoints``) and weight averaging
(``averaging``).

Imports from every room below it (foundation to ``training``)."""
