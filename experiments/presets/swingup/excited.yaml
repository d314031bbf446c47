# The paper's swing-up on demonstrations whose teacher adds 1 N of white command noise along the reference
# and in the hold, with the relabelled student beside the plain one (BENCHMARKS: "Swing-up from
# demonstrations alone, relabelled by the teacher's filter").
out: runs/swingup-excited
swing_excitation: 1.0
hold_excitation: 1.0
students:
- koopman-authors
- koopman-authors+relabel
sizes:
- 20
