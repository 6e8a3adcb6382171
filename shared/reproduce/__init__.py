"""The reproduction of the paper's Tables I and II: the plan of cells, row results, the report.

`ctxnav reproduce` (ctxnav.services.reproduce) runs the plan through the real cluster; this package
is what it and the report share: which rows exist and how each is trained (`plan`), the paper's
figures (`paper`), the files a row's result lives in and their intervals (`results`), and the
report itself (`report`).
"""
