"""The numbers the paper reports, as plain data: one place for the study, the notebooks and the README.

Every value is the authors' report, copied by hand from the tables of the LaTeX source
(``../shared/paper/c2f-ms-transformer.tex``; nothing is parsed at import time). Tables are numbered
in order of appearance, I to XIII; each structure below names its table and source lines. Cite a
value as "Table N of the paper" (``TABLE`` gives N for the two accuracy tables).

Errors are median position / orientation errors in metres / degrees, per scene, and the table's
own average over scenes. The c2f-MS-Transformer rows were measured with the authors' released
test code, which takes the true scene's centroids and the true pose's cluster (an oracle-cluster
protocol; see ``../shared/reference/README.md``), so they are not what a query without ground
truth would get. Rows of other methods are quoted by the paper from their own publications.

Scene keys are the data sets' folder names, plus ``"average"``; dataset keys are ``"7scenes"``
and ``"cambridge"``. A cell the paper leaves empty is left out (or ``None`` where a tuple needs
a place), never filled in.
"""

from __future__ import annotations

Pair = tuple[float, float]  # (metres, degrees)

AVERAGE = "average"
SCENES: dict[str, tuple[str, ...]] = {
    "7scenes": ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"),
    "cambridge": ("KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch"),
}
# Which table each dataset's MEDIAN_ERRORS come from, and its lines in the LaTeX source.
TABLE = {"cambridge": "Table II", "7scenes": "Table III"}
TABLE_LINES = {"cambridge": (623, 698), "7scenes": (700, 810)}

# The family each row of Tables II and III is listed under (the tables' rotated group labels).
# The Cambridge table lists MapNet twice, under Seq. (1.08 m, 1.9°, ...) and under SS-APR
# (1.07 m, 1.89°, ...); the Seq. row is "MapNet (Seq.)" here, also in 7Scenes (its only MapNet).
FAMILY = {
    "Active Search": "SbP",
    "InLoc": "SbP",
    "DSAC": "SCR",
    "DSAC++": "SCR",
    "DSAC*": "SCR",
    "LsG": "Seq.",
    "MapNet (Seq.)": "Seq.",
    "GL-Net": "Seq.",
    "VLocNet": "Seq.",
    "VLocNet++": "Seq.",
    "VLAD": "IR",
    "VLAD+Inter": "IR",
    "NN-Net": "RPR",
    "RelocNet": "RPR",
    "EssNet": "RPR",
    "NC-EssNet": "RPR",
    "RelocGNN": "RPR",
    "CamNet": "RPR",
    "PoseNet": "SS-APR",
    "BayesianPN": "SS-APR",
    "LSTM-PN": "SS-APR",
    "SVS-Pose": "SS-APR",
    "GPoseNet": "SS-APR",
    "PoseNetLearn": "SS-APR",
    "GeoPoseNet": "SS-APR",
    "MapNet": "SS-APR",
    "IRPNet": "SS-APR",
    "AttLoc": "SS-APR",
    "MSPN": "MS-APR",
    "MS-Transformer": "MS-APR",
    "c2f-MS-Transformer w/o init": "MS-APR",
    "c2f-MS-Transformer": "MS-APR",
}

# Table II (Cambridge Landmarks), source lines 623-698, rows in the table's order. The paper
# writes "MS-Trans" and "c2f-MS-Trans (ours)"; "w/o init" is c2f trained from scratch, the plain
# c2f row is initialised from MS-Transformer. Two printed averages are not the mean of their
# row's scenes, beyond rounding: InLoc (printed 0.11 m, 0.5°; mean 0.58 m, 0.75°) and LSTM-PN
# (printed 5.57°; mean 5.515°). Both are kept as printed.
# fmt: off
_CAMBRIDGE_ROWS: dict[str, tuple[Pair, ...]] = {
    # method                       KingsCollege  OldHospital   ShopFacade    StMarysChurch average
    "Active Search":               ((0.42, 0.6),  (0.44, 1.0),  (0.12, 0.40), (0.19, 0.5),  (0.29, 0.63)),
    "InLoc":                       ((0.18, 0.6),  (1.2, 0.6),   (0.48, 1.0),  (0.46, 0.8),  (0.11, 0.5)),
    "DSAC":                        ((0.30, 0.5),  (0.33, 0.6),  (0.09, 0.4),  (0.55, 1.6),  (0.31, 0.78)),
    "DSAC++":                      ((0.18, 0.3),  (0.20, 0.3),  (0.06, 0.3),  (0.13, 0.4),  (0.14, 0.33)),
    "DSAC*":                       ((0.18, 0.3),  (0.21, 0.4),  (0.05, 0.3),  (0.15, 0.5),  (0.15, 0.4)),
    "MapNet (Seq.)":               ((1.08, 1.9),  (1.94, 3.9),  (1.49, 4.2),  (2.00, 4.5),  (1.63, 3.6)),
    "GL-Net":                      ((0.59, 0.7),  (1.88, 2.8),  (0.50, 2.9),  (1.90, 3.3),  (1.22, 2.4)),
    "VLocNet":                     ((0.83, 1.42), (1.07, 2.41), (0.59, 3.53), (0.63, 3.91), (0.78, 2.81)),
    "VLAD":                        ((2.80, 5.7),  (4.01, 7.1),  (1.11, 7.6),  (2.31, 8.0),  (2.56, 7.1)),
    "VLAD+Inter":                  ((1.48, 4.5),  (2.68, 4.6),  (0.90, 4.3),  (1.62, 6.1),  (1.67, 4.9)),
    "EssNet":                      ((0.76, 1.9),  (1.39, 2.8),  (0.84, 4.3),  (1.32, 4.7),  (1.08, 3.4)),
    "NC-EssNet":                   ((0.61, 1.6),  (0.95, 2.7),  (0.70, 3.4),  (1.12, 3.6),  (0.85, 2.8)),
    "RelocGNN":                    ((0.48, 1.0),  (1.14, 2.5),  (0.48, 2.5),  (1.52, 3.2),  (0.91, 2.3)),
    "PoseNet":                     ((1.92, 5.40), (2.31, 5.38), (1.46, 8.08), (2.65, 8.48), (2.08, 6.83)),
    "BayesianPN":                  ((1.74, 4.06), (2.57, 5.14), (1.25, 7.54), (2.11, 8.38), (1.91, 6.28)),
    "LSTM-PN":                     ((0.99, 3.65), (1.51, 4.29), (1.18, 7.44), (1.52, 6.68), (1.30, 5.57)),
    "SVS-Pose":                    ((1.06, 2.81), (1.50, 4.03), (0.63, 5.73), (2.11, 8.11), (1.32, 5.17)),
    "GPoseNet":                    ((1.61, 2.29), (2.62, 3.89), (1.14, 5.73), (2.93, 6.46), (2.07, 4.59)),
    "PoseNetLearn":                ((0.99, 1.06), (2.17, 2.94), (1.05, 3.97), (1.49, 3.43), (1.42, 2.85)),
    "GeoPoseNet":                  ((0.88, 1.04), (3.20, 3.29), (0.88, 3.78), (1.57, 3.32), (1.63, 2.86)),
    "MapNet":                      ((1.07, 1.89), (1.94, 3.91), (1.49, 4.22), (2.00, 4.53), (1.62, 3.64)),
    "IRPNet":                      ((1.18, 2.19), (1.87, 3.38), (0.72, 3.47), (1.87, 4.94), (1.41, 3.50)),
    "MSPN":                        ((1.73, 3.65), (2.55, 4.05), (2.92, 7.49), (2.67, 6.18), (2.47, 5.34)),
    "MS-Transformer":              ((0.83, 1.47), (1.81, 2.39), (0.86, 3.07), (1.62, 3.99), (1.28, 2.73)),
    "c2f-MS-Transformer w/o init": ((0.82, 2.34), (2.10, 2.79), (0.90, 3.21), (1.27, 3.69), (1.27, 3.01)),
    "c2f-MS-Transformer":          ((0.70, 2.69), (1.48, 2.94), (0.59, 2.88), (1.14, 3.88), (0.98, 3.10)),
}

# Table III (7Scenes), source lines 700-810, rows in the table's order; "Kitchen" is redkitchen.
# Two printed averages disagree with the mean of their row's scenes, beyond rounding: InLoc
# (printed 1.44°; mean 1.38°) and MSPN (printed 7.56°, as AttLoc's; mean 8.41°). Kept as printed.
_SEVEN_SCENES_ROWS: dict[str, tuple[Pair, ...]] = {
    # method                       chess          fire           heads          office
    #                              pumpkin        redkitchen     stairs         average
    "Active Search":               ((0.04, 2.0),  (0.03, 1.5),   (0.02, 1.5),   (0.09, 3.6),
                                    (0.08, 3.1),  (0.07, 3.4),   (0.03, 2.2),   (0.05, 2.47)),
    "InLoc":                       ((0.03, 1.05), (0.03, 1.07),  (0.02, 1.16),  (0.03, 1.05),
                                    (0.05, 1.55), (0.04, 1.31),  (0.09, 2.47),  (0.04, 1.44)),
    "DSAC":                        ((0.02, 0.7),  (0.03, 1.0),   (0.02, 1.30),  (0.03, 1.0),
                                    (0.05, 1.30), (0.05, 1.5),   (1.90, 49.4),  (0.30, 8.03)),
    "DSAC++":                      ((0.02, 0.5),  (0.02, 0.9),   (0.01, 0.8),   (0.03, 0.7),
                                    (0.04, 1.1),  (0.04, 1.1),   (0.09, 2.6),   (0.04, 1.10)),
    "DSAC*":                       ((0.02, 1.1),  (0.02, 1.0),   (0.01, 1.8),   (0.03, 1.2),
                                    (0.04, 1.4),  (0.03, 1.7),   (0.04, 1.4),   (0.03, 1.37)),
    "LsG":                         ((0.09, 3.3),  (0.26, 10.9),  (0.17, 12.7),  (0.18, 5.5),
                                    (0.20, 3.7),  (0.23, 4.9),   (0.23, 11.3),  (0.19, 7.47)),
    "MapNet (Seq.)":               ((0.08, 3.3),  (0.27, 11.7),  (0.18, 13.3),  (0.17, 5.2),
                                    (0.22, 4.0),  (0.23, 4.9),   (0.30, 12.1),  (0.21, 7.78)),
    "GL-Net":                      ((0.08, 2.8),  (0.26, 8.9),   (0.17, 11.4),  (0.18, 13.3),
                                    (0.15, 2.8),  (0.25, 4.5),   (0.23, 8.8),   (0.19, 7.50)),
    "VLocNet":                     ((0.04, 1.71), (0.04, 5.34),  (0.05, 6.64),  (0.04, 1.95),
                                    (0.04, 2.28), (0.04, 2.20),  (0.10, 6.48),  (0.05, 3.80)),
    "VLocNet++":                   ((0.02, 1.44), (0.01, 1.39),  (0.02, 0.99),  (0.02, 1.14),
                                    (0.02, 1.45), (0.03, 2.27),  (0.02, 1.08),  (0.02, 1.39)),
    "VLAD":                        ((0.21, 12.5), (0.33, 13.8),  (0.15, 14.9),  (0.28, 11.2),
                                    (0.31, 11.2), (0.30, 11.3),  (0.25, 12.3),  (0.26, 12.46)),
    "VLAD+Inter":                  ((0.18, 10.0), (0.33, 12.4),  (0.14, 14.3),  (0.25, 10.1),
                                    (0.26, 9.4),  (0.27, 11.1),  (0.24, 14.7),  (0.24, 11.71)),
    "NN-Net":                      ((0.13, 6.5),  (0.26, 12.7),  (0.14, 12.3),  (0.21, 7.4),
                                    (0.24, 6.4),  (0.24, 8.0),   (0.27, 11.8),  (0.21, 9.30)),
    "RelocNet":                    ((0.12, 4.1),  (0.26, 10.4),  (0.14, 10.5),  (0.18, 5.3),
                                    (0.26, 4.2),  (0.23, 5.1),   (0.28, 7.5),   (0.21, 6.73)),
    "EssNet":                      ((0.13, 5.1),  (0.27, 10.1),  (0.15, 9.9),   (0.21, 6.9),
                                    (0.22, 6.1),  (0.23, 6.9),   (0.32, 11.2),  (0.22, 8.03)),
    "NC-EssNet":                   ((0.12, 5.6),  (0.26, 9.6),   (0.14, 10.7),  (0.20, 6.7),
                                    (0.22, 5.7),  (0.22, 6.3),   (0.31, 7.9),   (0.21, 7.50)),
    "RelocGNN":                    ((0.08, 2.7),  (0.21, 7.5),   (0.13, 8.70),  (0.15, 4.1),
                                    (0.15, 3.5),  (0.19, 3.7),   (0.22, 6.5),   (0.16, 5.24)),
    "CamNet":                      ((0.04, 1.73), (0.03, 1.74),  (0.05, 1.98),  (0.04, 1.62),
                                    (0.04, 1.64), (0.04, 1.63),  (0.04, 1.51),  (0.04, 1.69)),
    "PoseNet":                     ((0.32, 8.12), (0.47, 14.4),  (0.29, 12.0),  (0.48, 7.68),
                                    (0.47, 8.42), (0.59, 8.64),  (0.47, 13.8),  (0.44, 10.44)),
    "BayesianPN":                  ((0.37, 7.24), (0.43, 13.7),  (0.31, 12.0),  (0.48, 8.04),
                                    (0.61, 7.08), (0.58, 7.54),  (0.48, 13.1),  (0.47, 9.81)),
    "LSTM-PN":                     ((0.24, 5.77), (0.34, 11.9),  (0.21, 13.7),  (0.30, 8.08),
                                    (0.33, 7.00), (0.37, 8.83),  (0.40, 13.7),  (0.31, 9.85)),
    "GPoseNet":                    ((0.20, 7.11), (0.38, 12.3),  (0.21, 13.8),  (0.28, 8.83),
                                    (0.37, 6.94), (0.35, 8.15),  (0.37, 12.5),  (0.31, 9.95)),
    "PoseNetLearn":                ((0.14, 4.50), (0.27, 11.8),  (0.18, 12.1),  (0.20, 5.77),
                                    (0.25, 4.82), (0.24, 5.52),  (0.37, 10.6),  (0.24, 7.87)),
    "GeoPoseNet":                  ((0.13, 4.48), (0.27, 11.3),  (0.17, 13.0),  (0.19, 5.55),
                                    (0.26, 4.75), (0.23, 5.35),  (0.35, 12.4),  (0.23, 8.12)),
    "IRPNet":                      ((0.13, 5.64), (0.25, 9.67),  (0.15, 13.1),  (0.24, 6.33),
                                    (0.22, 5.78), (0.30, 7.29),  (0.34, 11.6),  (0.23, 8.49)),
    "AttLoc":                      ((0.10, 4.07), (0.25, 11.4),  (0.16, 11.8),  (0.17, 5.34),
                                    (0.21, 4.37), (0.23, 5.42),  (0.26, 10.5),  (0.20, 7.56)),
    "MSPN":                        ((0.09, 4.76), (0.29, 10.5),  (0.16, 13.1),  (0.16, 6.80),
                                    (0.19, 5.50), (0.21, 6.61),  (0.31, 11.6),  (0.20, 7.56)),
    "MS-Transformer":              ((0.11, 4.66), (0.24, 9.60),  (0.14, 12.2),  (0.17, 5.66),
                                    (0.18, 4.44), (0.17, 5.94),  (0.26, 8.45),  (0.18, 7.28)),
    "c2f-MS-Transformer w/o init": ((0.10, 4.97), (0.23, 9.46),  (0.13, 12.4),  (0.17, 5.71),
                                    (0.17, 4.48), (0.17, 6.23),  (0.25, 9.62),  (0.18, 7.55)),
    "c2f-MS-Transformer":          ((0.10, 4.60), (0.24, 9.88),  (0.12, 12.3),  (0.16, 5.64),
                                    (0.16, 4.42), (0.16, 6.39),  (0.25, 7.76),  (0.17, 7.28)),
}
# fmt: on

# MEDIAN_ERRORS[dataset][method][scene] = (metres, degrees): Tables II and III as dicts. The rows
# above are written in the tables' column order to be checked against the paper at a glance;
# this only names their columns.
MEDIAN_ERRORS: dict[str, dict[str, dict[str, Pair]]] = {
    dataset: {method: dict(zip((*SCENES[dataset], AVERAGE), row, strict=True)) for method, row in rows.items()}
    for dataset, rows in (("cambridge", _CAMBRIDGE_ROWS), ("7scenes", _SEVEN_SCENES_ROWS))
}

# Table V (multi-dataset learning), source lines 847-863: average of the median errors per
# dataset, MULTI_DATASET[method][dataset] = (m, deg). The single-scene APR is Kendall et al.'s
# learned-weights PoseNet (PoseNetLearn of Tables II/III; Table II prints its Cambridge average as
# 1.42 m, here 1.43 m). The two multi-scene rows repeat the average columns of Tables II and III.
MULTI_DATASET: dict[str, dict[str, Pair]] = {
    "Single-scene APR (PoseNetLearn)": {"cambridge": (1.43, 2.85), "7scenes": (0.24, 7.87)},
    "MS-Transformer multi-scene": {"cambridge": (1.28, 2.73), "7scenes": (0.18, 7.28)},
    "MS-Transformer multi-dataset": {"cambridge": (1.50, 2.57), "7scenes": (0.22, 6.78)},
    "c2f-MS-Transformer multi-scene": {"cambridge": (0.98, 3.10), "7scenes": (0.17, 7.28)},
    "c2f-MS-Transformer multi-dataset": {"cambridge": (1.59, 2.64), "7scenes": (0.28, 6.44)},
}
# Text beside Table V (source line 845): average scene-classification accuracy across scenes.
SCENE_CLASSIFICATION_ACCURACY_PERCENT = 98.9

# Sentences of the paper that the accuracy study tests (c2f.study.claims), verbatim from the
# LaTeX source with the line each starts on and its section; a "%" that ends a source line joins
# it to the next, as LaTeX reads it (tests/test_claims.py finds every quote at its line).
QUOTES: dict[str, tuple[int, str, str]] = {
    "abstract_single_scene": (
        47,
        "Abstract",
        "has been shown to exceed both multi-scene and state-of-the-art single-scene absolute pose regressors",
    ),
    "lowest_average_position": (
        613,
        "IV-B",
        "our method achieves the lowest average positional error for both indoor and outdoor localization",
    ),
    "most_scenes": (
        615,
        "IV-B",
        "In most of the scenes reported, c2f-MS-Transformer outperforms our previous method "
        "\\cite{shavit2021learning} in both position and orientation accuracy.",
    ),
    "table_v_single_scene": (
        839,
        "IV-B",
        "our model still maintains competitive performance and outperforms the single-scene model.",
    ),
    "scene_classification": (
        843,
        "IV-B",
        "We also evaluated the ability of our model to correctly classify the scene of the input query image. "
        "Our model achieves an average accuracy of $98.9\\%$ (across scenes)",
    ),
    "k4_best": (
        1108,
        "IV-D",
        "For mid- and large- scale scenes (CambridgeLandmarks), $k=4$ yields the best results",
    ),
    "others_similar": (1109, "IV-D", "with a similar performance obtained also for other choices"),
    "one_cluster_best": (
        1111,
        "IV-D",
        "When considering small-scale scenes (7scenes dataset), the choice of $k$ has a significant effect on "
        "position estimation, with the best performance obtained using a single cluster.",
    ),
    "partitioning_helps": (
        1113,
        "IV-D",
        "The results show the advantage of partitioning a scene into smaller subareas when learning to regress "
        "positions for mid- or large-scale scenes.",
    ),
    "division_orientation": (
        1117,
        "IV-D",
        "When considering orientation regression, the division improves performance, but, the results are less "
        "consistent and significant.",
    ),
    "memory_flat": (
        1157,
        "IV-D",
        "The memory footprint of our model remains relatively constant, where increasing from 4 to 1000 scenes "
        "adds only 2MB.",
    ),
    "runtime_flat": (1160, "IV-D", "runtime of the model remains constant in the range of 4-100 scenes"),
}

# Table VI (backbone ablation, 7Scenes, c2f w/o init), source lines 981-995: average (m, deg).
BACKBONE_ABLATION: dict[str, Pair] = {
    "ResNet50": (0.19, 8.60),
    "EfficientNet-B0": (0.18, 7.55),  # the chosen model
    "EfficientNet-B1": (0.17, 7.26),
}
# Table VII (activation-map resolutions A_x / A_q, 7Scenes), source lines 1020-1051: average
# (m, deg), keyed by the (height, width, channels) of the position and orientation maps.
ACTIVATION_MAP_ABLATION: dict[tuple[tuple[int, int, int], tuple[int, int, int]], Pair] = {
    ((28, 28, 40), (28, 28, 40)): (0.22, 7.42),
    ((14, 14, 112), (28, 28, 40)): (0.18, 7.55),  # the chosen model
    ((7, 7, 320), (28, 28, 40)): (0.19, 8.32),
    ((14, 14, 112), (14, 14, 112)): (0.19, 7.96),
}
# Table VIII (layers per encoder and decoder, 7Scenes), source lines 1069-1082; 6 is chosen.
LAYERS_ABLATION: dict[int, Pair] = {2: (0.19, 8.21), 4: (0.18, 7.62), 6: (0.18, 7.55), 8: (0.18, 7.47)}
# Table IX (Transformer latent dimension C_d, 7Scenes), source lines 1083-1099; 256 is chosen.
LATENT_DIM_ABLATION: dict[int, Pair] = {64: (0.19, 8.32), 128: (0.18, 7.32), 256: (0.18, 7.55), 512: (0.18, 7.21)}

# Table X (number of clusters), source lines 1122-1139: CLUSTER_ABLATION[(Kx, Kq)][dataset] =
# average (m, deg). Kx = 1, Kq = 2 has no Cambridge entry ("---"). The Cambridge models were
# trained for 400 epochs (text, line 1111). The bold (chosen) Cambridge row is 4/4, the same
# numbers as Table II's "w/o init" row, although the 2/2 row prints a lower position error.
CLUSTER_ABLATION: dict[tuple[int, int], dict[str, Pair]] = {
    (8, 8): {"cambridge": (1.69, 3.06), "7scenes": (0.25, 7.93)},
    (4, 4): {"cambridge": (1.27, 3.01), "7scenes": (0.24, 7.61)},
    (2, 2): {"cambridge": (1.09, 3.16), "7scenes": (0.20, 7.45)},
    (1, 2): {"7scenes": (0.18, 7.55)},
}
CHOSEN_CLUSTERS = {"cambridge": (4, 4), "7scenes": (1, 2)}  # Table X's bold rows

# Table XI (scalability), source lines 1169-1187: SCALABILITY[num_scenes][layers] =
# (runtime ms, memory MB), for 2 and 6 layers in every encoder and decoder. The table names no
# device; Table XII quotes the 6-layer model's 35 ms as measured on a GTX 1080.
SCALABILITY: dict[int, dict[int, Pair]] = {
    1: {2: (18.8, 40.8), 6: (34.6, 74.6)},
    4: {2: (18.8, 40.8), 6: (35.0, 74.6)},
    7: {2: (19.2, 40.8), 6: (35.2, 74.6)},
    10: {2: (19.2, 40.8), 6: (35.2, 74.6)},
    100: {2: (19.6, 41.0), 6: (35.4, 74.8)},
    500: {2: (21.0, 41.8), 6: (41.0, 75.6)},
    1000: {2: (27.0, 42.8), 6: (58.6, 76.7)},
}
# Model sizes: 74.6 MB (6 layers) and 40.8 MB (2 layers) appear only as Table XI's memory column,
# not in the text; here they are its one-scene entries.
MODEL_SIZE_MB = {6: SCALABILITY[1][6][1], 2: SCALABILITY[1][2][1]}

# Table XII (runtime and model size), source lines 1208-1229: network -> (time ms, size MB or
# None where the table prints "--", GPU). "Ours" is c2f-MS-Transformer; "TRT" its TensorRT build.
RUNTIME_AND_SIZE: dict[str, tuple[float, float | None, str]] = {
    "DSAC* (2080TI)": (30.0, 30.0, "2080TI"),
    "DSAC* (K80)": (75.0, 30.0, "K80"),
    "DSAC": (1500.0, None, "1080"),
    "Brachmann": (1000.0, None, "1080"),
    "Duong": (50.0, None, "1080"),
    "PoseNet": (7.8, 26.7, "1080"),
    "Ours (6 layers)": (35.0, 75.0, "1080"),
    "Ours (2 layers)": (19.0, 42.0, "1080"),
    "Ours-TRT (6 layers)": (6.1, 48.2, "2080TI"),
}
# The TensorRT paragraph above Table XII (source lines 1199-1207). The text's "27% reduction" is
# not 48.2 MB against Table XI's 74.6 MB (that would be 35%); kept as printed.
TRT_RUNTIME_MS = 6.1
TRT_SPEEDUP = 5.77
TRT_MODEL_SIZE_MB = 48.2
TRT_SIZE_REDUCTION_PERCENT = 27.0
TRT_TIMES_FASTER_THAN_DSAC_STAR = 4.9

# Table XIII (storage order of magnitude, 1000 images per scene), source lines 1230-1248:
# scheme -> (10 scenes, 100 scenes).
STORAGE: dict[str, tuple[str, str]] = {
    "SbP (InLoc)": ("TB", "TB"),
    "SCR (DSAC)": ("GB", "GB"),
    "SCR (ref. 9665967)": ("MB", "GB"),
    "RPR (RelocNet)": ("GB", "GB"),
    "Single-scene APR (PoseNet)": ("MB", "GB"),
    "Multi-scene APR (ours)": ("MB", "MB"),
}

# Table I (training time), source lines 584-597.
TRAINING_TIME: dict[str, dict[str, int]] = {
    "cambridge": {"images": 3834, "epochs": 550, "hours": 24},
    "7scenes": {"images": 26000, "epochs": 30, "hours": 10},
}


def median_error(dataset: str, method: str, scene: str = AVERAGE) -> Pair:
    """The paper's (metres, degrees) for ``method`` on ``scene`` of ``dataset`` (Tables II, III)."""
    if dataset not in MEDIAN_ERRORS:
        raise KeyError(f"unknown dataset {dataset!r}; the paper's are {sorted(MEDIAN_ERRORS)}")
    rows = MEDIAN_ERRORS[dataset]
    if method not in rows:
        raise KeyError(f"{TABLE[dataset]} has no row {method!r}; its rows are {list(rows)}")
    if scene not in rows[method]:
        raise KeyError(f"{TABLE[dataset]} gives {method!r} no {scene!r}; it gives {list(rows[method])}")
    return rows[method][scene]


def methods(dataset: str, family: str | None = None) -> list[str]:
    """The rows of ``dataset``'s table in the paper's order, optionally only one ``FAMILY``."""
    return [method for method in MEDIAN_ERRORS[dataset] if family is None or FAMILY[method] == family]
