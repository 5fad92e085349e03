"""Stage 8, the laboratory: the thesis's experiments as data, run into records
(:mod:`.experiments`), and the report that sets every record beside the thesis
(:mod:`.report`)."""
