"""Data: the labels table, readers of the raw 7-Scenes and Cambridge layouts, the synthetic renderer and the torch Dataset."""
