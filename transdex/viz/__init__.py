"""Rerun views of TransDex data: raw sessions, dataset episodes (with a policy's predictions), and the
pre-training network's reconstructions. Each view is one function that writes one ``.rrd`` file:

- ``session_view.write_session_view(session_dir, out_rrd)``
- ``episode_view.write_episode_view(dataset_path, episode, out_rrd, policy_checkpoint=None)``
- ``recon_view.write_recon_view(checkpoint, corpus_path, indices, out_rrd, mask_ratio)`` and
  ``recon_view.write_recon_frame_view(checkpoint, dataset_path, frame, out_rrd, mask_ratio)``

``recording.open_viewer(out_rrd, serve=...)`` opens the result in the native or the web viewer.
The modules import rerun (and the recon view torch) when imported; this package itself imports nothing.
docs/viz.md shows each view and the command that made it.
"""
