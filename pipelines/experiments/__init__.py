"""The paper's single-robot comparisons regenerated on twin units, one command each (DESIGN §2, §3.4).

`fleet experiment {structure,inputs,amount,existing,fp-handling,thresholds,all} --scale S` records
the unit's Table I/II data on the twin, trains three seeds per configuration, evaluates with the
DD / DF / FPn contract and writes a Markdown table next to reference/003's published numbers.
"""
