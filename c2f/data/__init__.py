"""Data: the labels table, readers of the raw 7-Scenes and Cambridge layouts, the synthetic renderer,
the sample order and the torch Dataset."""
