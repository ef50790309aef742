"""Optional training recipe: drives the Ultralytics ``yolo`` CLI as a subprocess.

Never imported by sard's runtime. Ultralytics (AGPL-3.0) comes from the optional extra
``pip install 'sard[train]'``; everything it trains is AGPL-3.0 too.
"""
