"""The reproduction report: ``writer`` runs the catalog's experiments and writes the files, ``markdown`` renders
the text, ``folder`` stages, locks and swaps the output folder."""
