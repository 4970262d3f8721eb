"""The stacking / arrange task: three cubes on a 3x3 table, a goal of three cells of a 3x3x3 grid."""
