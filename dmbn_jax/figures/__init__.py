"""Figures drawn on ``matplotlib.figure.Figure`` (no backend picked): the shared plots
(``plots``) and the quickstart figure a training command writes after training
(``quickstart``). Training never imports this package."""
