# Fig. 5.10: case-level (one decision per episode, by majority vote) confusion matrices of the
# five methods of Table 5.1, side by side in confusions_case.png of the comparison run.
extends: table_5_1_methods.yaml
name: fig-5-10-case
