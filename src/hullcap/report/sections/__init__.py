"""The report's sections, one module each, in page order: :mod:`.summary`, :mod:`.tracking`,
:mod:`.silhouettes`, :mod:`.joint_error`, :mod:`.overlays`, :mod:`.surfaces`, :mod:`.template`,
:mod:`.scene`, :mod:`.files`. Each ``<name>_section(...)`` returns the section's HTML, or a note saying why it
is omitted."""
