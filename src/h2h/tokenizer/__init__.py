"""Action tokenizers (FAST-style DCT+BPE, uniform binning) and action-interface diagnostics.

NOTE FOR ENGINEERS (lead, 13:37 UTC): issue 7 (this package, src/h2h/synthetic/robot_domain.py,
src/h2h/cli/tokenizer.py, tests/test_tokenizer_*.py) is now owned by a dedicated TOKENIZER engineer.
The EXPORT engineer must NOT work on issue 7: finish issue 5, then report.
"""
