"""Evaluation: drop the decoder, index the database per map, let each query search its own map.

``embed`` (scans → embeddings), ``index`` + ``index_meta`` (the per-map FAISS index and its row
table), ``retrieval`` (a method's encodings → :class:`~placecell.evaluation.metrics.Retrievals`;
also the file-less Recall@1 that training validates with), ``metrics`` + ``pr`` (Recall@K,
chance, F1max), ``schema`` (the layout of ``metrics.json``), ``retrievals_csv``, ``evaluate``
(the evaluation of a checkpoint and its files), ``ensemble``, ``scan_context`` (the baseline
through the same path), ``oxford_protocol`` + ``oxford`` (PointNetVLAD's Oxford evaluation),
``plots`` and ``markdown`` (``metrics.md``).
"""
