// A comparison section set from a study's result: finding, settings, tables, figures, then the
// study's own paragraphs, and where the full per-run tables are.
#import "../blocks.typ": all-figures, all-tables, findings, paras

#let study(s) = {
  findings(s.findings)
  all-tables(s)
  all-figures(s)
  paras(s.text)
  let files = s.data.csv_files
  if files.len() > 0 {
    text(9pt)[Full tables beside this PDF: #files.map(raw).join(", ").]
  }
}
