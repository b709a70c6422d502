"""File formats, read in one place and never at import: the package's data files (:mod:`.package`, through
importlib.resources), drive-cycle CSV (:mod:`.cycles`), engine map CSV (:mod:`.engine_maps`), tyre files
(:mod:`.tires`: the coefficient JSON and the .tir property file) and pump/motor loss tables (:mod:`.pump_motor_maps`:
the shipped table and a supplier's map). Each reader checks what it reads and names the file, the line and the
problem; the models take the arrays, tables and values it returns, and the components read no file."""
