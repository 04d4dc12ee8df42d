"""The paper's Table 1 (Tsutsui et al., ICMI 2018), transcribed for the estimators that re-implement its methods.

Each built-in estimator that re-implements one of the paper's methods declares its row
(``Estimator.paper = TABLE1["<estimator name>"]``); the leaderboard's reference table is
made of these declarations. Absolute error ``(mean, std)`` per ground-truth bin, degrees per
five frames (~0.17 s), as printed; the WME is the paper's own.
"""

from __future__ import annotations

from hmbench.estimator import PaperResult

_ROWS = (  # hmbench estimator, the paper's name, (mean, std) per bin, reported WME; in the paper's order
    ("linreg", "Linear Regression", ((2.0, 1.0), (2.9, 1.4), (8.1, 1.6), (13.4, 1.5), (18.7, 1.4), (23.8, 1.5),
                                     (28.3, 1.4), (33.6, 1.7), (38.6, 1.5), (43.6, 1.3)), 21.3),
    ("homography", "Camera Geometry [14]", ((1.8, 9.4), (4.2, 16.7), (9.3, 25.6), (11.3, 21.7), (14.1, 28.0),
                                            (28.0, 39.0), (43.6, 50.3), (42.5, 44.1), (64.5, 50.8),
                                            (61.4, 51.8)), 28.1),
    ("vgg-flow", "Flow", ((1.5, 2.7), (5.0, 5.0), (6.4, 6.2), (7.1, 6.3), (9.0, 6.0), (8.8, 5.3), (8.1, 6.0),
                          (8.7, 6.5), (9.6, 7.8), (10.9, 4.9)), 7.5),
    ("vgg-flow-visual", "Flow+Visual", ((2.7, 3.6), (5.5, 5.5), (6.1, 5.3), (6.9, 5.4), (6.8, 5.1), (7.0, 4.4),
                                        (8.8, 5.6), (8.1, 5.7), (10.8, 7.4), (16.4, 6.7)), 7.9),
    ("vgg-flow-visual-late", "Flow+Visual (Late Fusion)", ((4.8, 3.7), (8.1, 5.4), (7.9, 5.8), (8.2, 5.3), (8.1, 4.9),
                                                           (6.6, 4.6), (6.4, 5.0), (7.4, 5.3), (10.9, 7.1),
                                                           (13.8, 5.6)), 8.2),
    ("vgg-flow-double-visual", "Flow+Double Visual", ((2.6, 3.6), (6.7, 5.2), (6.8, 5.8), (6.7, 6.3), (7.3, 5.4),
                                                      (6.7, 4.7), (6.7, 5.5), (8.4, 5.8), (11.4, 6.4), (16.3, 6.6)),
     8.0),
    ("vgg-double-visual", "Double Visual", ((12.6, 7.7), (12.4, 8.0), (11.2, 6.9), (10.1, 6.4), (6.7, 4.4),
                                            (6.2, 3.6), (4.5, 3.9), (7.3, 5.9), (11.4, 5.8), (16.6, 4.6)), 9.9),
    ("flownet-whole", "Tune whole FlowNet⁺", ((23.3, 1.2), (18.4, 1.4), (13.1, 1.4), (7.9, 1.4), (2.6, 1.4),
                                              (2.5, 1.5), (7.0, 1.4), (12.3, 1.6), (17.5, 1.3), (22.3, 1.3)), 12.7),
    ("flownet-last", "Tune last FlowNet⁺", ((3.8, 4.9), (5.6, 6.4), (7.2, 6.6), (7.7, 6.6), (7.5, 6.0), (7.5, 5.1),
                                            (6.7, 4.6), (7.8, 4.9), (7.0, 5.6), (11.5, 7.8)), 7.2),
    ("flownet-finetune", "Fine-tune FlowNet⁺", ((2.4, 3.8), (3.7, 5.0), (5.0, 5.7), (4.8, 4.6), (5.9, 4.5),
                                                (5.4, 4.4), (6.8, 5.1), (7.8, 5.0), (8.2, 5.2), (11.2, 7.2)), 6.1),
    ("flownet-only", "Tune FlowNet⁺ only", ((2.1, 2.4), (3.1, 3.5), (4.7, 5.2), (5.5, 4.5), (6.2, 5.0), (6.3, 4.6),
                                            (6.5, 5.1), (9.2, 5.8), (7.8, 6.1), (14.1, 9.7)), 6.5),
)

#: hmbench estimator name -> its method's row of the paper's Table 1.
TABLE1: dict[str, PaperResult] = {name: PaperResult(method, row, bins, wme)
                                  for row, (name, method, bins, wme) in enumerate(_ROWS, start=1)}
